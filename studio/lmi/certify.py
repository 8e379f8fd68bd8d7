"""Certify the paper's controllers over a problem's parameter box (stage *certify*, solver side).

For each controller: the sound cover of :mod:`studio.cover` (affine lift, grid, entrywise remainder
bounds, exact deflation of a proven unit-circle mode), refined per parameter where the remainder is what
stands in the way (:func:`refine_counts`), the PDLF (or QS) multiplier LMIs of :mod:`studio.lmi.analysis`,
the best certified rate ρ* (:func:`best_certified_rate`) and the parameter margin γ* (largest scaling of the
box about the nominal point whose whole continuum is certified stable). Everything needed to re-check the
result without a solver goes into the certificate (:mod:`studio.certificate`). Where nothing can be proven
the entry says why, with the numbers.

**Where the time goes and what is done about it** (``benchmarks/certify.py``). Each SDP of a 32-node
quarter-car cover costs 0.2-0.5 s of Clarabel and, the first time a shape is seen, about as much cvxpy
canonicalisation; everything else is milliseconds. So the searches spend solves sparingly:

* one compiled DPP problem per shape (:mod:`studio.lmi.analysis`); the LMI at rate 1 that the refinement
  solved is the first point of the rate search (no second solve of the same problem);
* the rate search steers by the solver margin ``t(ρ)`` and by how far each solution descends, and pushes
  every solution down without a solver (:func:`_descend`: the LMIs are affine in ρ);
* the γ search brackets γ by the node spectral radii first (no solver), then solves from the top of that
  bracket downwards, and carries every solution *up* in γ without a solver (:func:`_transfer`: the
  solution at γ, moved into the coordinates of the cover at a larger γ by the exact congruence between the
  two covers' coordinates, re-checked in NumPy), which usually closes the bracket with two or three solves;
* lifts are cached per box, covers per γ within a search;
* independent controllers are certified in parallel processes on idle cores (:func:`certify_controllers`;
  forked, so the plant, the controllers and the problems compiled beforehand in the parent, one per shape,
  are inherited, not pickled). Threads do not help:
  Clarabel holds the GIL while it solves (measured: two threads took longer than the two solves in a row).

Every figure is still a proof: only status ``'optimal'`` is accepted, every solver solution and every
solution moved in ρ or γ is re-checked in NumPy against the LMIs of the cover it is claimed for.
"""

from __future__ import annotations

import dataclasses
import itertools
import multiprocessing
import queue as queue_mod
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import TYPE_CHECKING

import numpy as np

from ..box import Box
from ..certificate import (
    CHECK_TOL,
    UNIT_TOL,
    ControllerData,
    drop_unit_eigenvalues,
    reaches_unit_circle,
    round_down,
    round_up,
)
from ..cores import available_workers
from ..cover import ARGUMENT, affine_lift, cover_box
from ..discretize import readonly, zoh
from ..errors import IntervalUnsupported, ProblemError, StudioError
from ..loop import closed_loop_matrix
from . import DEFAULT_MAX_NODES
from ._solve import summarize
from .analysis import (
    DEFAULT_MARGIN,
    METHODS,
    LMIResult,
    lyapunov_lmi,
    precompile,
    recheck,
    repair_side,
)

if TYPE_CHECKING:
    from ..cover import Cover, Lift, MatrixSet
    from ..plant import SymbolicPlant
    from ..smc import Controller

__all__ = [
    "certify_controller",
    "certify_controllers",
    "proof_record",
    "refine_counts",
    "best_certified_rate",
    "physical_radius",
    "drop_unit_eigenvalues",
    "controller_record",
    "DEFAULT_MAX_NODES",
]

PUSH_TOL = 10 * CHECK_TOL
"""Slack a solution moved in ρ or γ without a solver must keep (10 x the checker's, so that an independent
re-check agrees)."""

Progress = Callable[[str], None] | None


def _say(progress: Progress, msg: str) -> None:
    if progress is not None:
        progress(msg)


def proof_record(cover: Cover, res: LMIResult, *, gamma: float, claim: str, solved_gamma: float | None = None) -> dict:
    """One checkable proof: the set, the matrices, the Lyapunov data and multipliers, the solver evidence.

    ``solved_gamma``: the γ whose cover the solver saw, if the solution was carried to ``gamma`` by
    :func:`_transfer` (re-checked in NumPy on the cover of ``gamma``).
    """
    lift = cover.lift
    return {
        "claim": claim,
        "gamma": float(gamma),
        "rate": float(res.rate),
        "method": res.method,
        "box": lift.theta_box.to_dict(),
        "lift": {
            "basis": list(lift.basis),
            "phi_box": lift.box.to_dict(),
            "X0": lift.X0.tolist(),
            "Xk": lift.Xk.tolist(),
            "C0": lift.C0.tolist(),
            "Ck": lift.Ck.tolist(),
            "coefficients": lift.coefficients,
            **({} if lift.monomials is None else {"monomials": np.asarray(lift.monomials, dtype=int).tolist()}),
            "n": lift.n,
            "m": lift.m,
            "p": lift.p,
            "Ts": lift.Ts,
            "proof": lift.proof,
        },
        "grid": {"counts": list(cover.counts), "nodes": cover.nodes.tolist(), "cells": [list(c) for c in cover.cells]},
        "remainder": {"kind": "entrywise", "entries": cover.entries.tolist()},
        "transform": {
            "scaling": cover.scaling.tolist(),
            "basis": cover.basis.tolist(),
            "lyapunov_transform": cover.lyapunov_transform.tolist(),
            "deflated": cover.deflated.tolist(),
        },
        "deflation": cover.deflation_proof,
        "matrices": cover.matrices.tolist(),
        "closed_loop": cover.full_matrices.tolist(),
        "P": [P.tolist() for P in res.P],
        "G": None if res.G is None else res.G.tolist(),
        "multipliers": {"ell": np.asarray(res.ell).tolist(), "lam": np.asarray(res.lam).tolist()},
        "solver": {**res.record.to_dict(), "t": res.t, "min_slack": float(np.min(res.slack)),
                   "solved_rate": float(res.solved_rate if res.solved_rate is not None else res.rate),
                   "solved_gamma": float(gamma if solved_gamma is None else solved_gamma)},
        "argument": ARGUMENT,
    }


# ------------------------------------------------------------------------------------------------ caches

_LIFTS: dict = {}


def _box_key(box: Box) -> tuple:
    return (box.names, tuple(box.lo), tuple(box.hi), tuple(box.nominal), tuple(sorted(box.fixed.items())))


def cached_lift(plant: SymbolicPlant, box: Box, Ts: float) -> Lift:
    """:func:`~studio.cover.affine_lift`, cached per (plant, box, Ts): the γ search and the screening of
    the synthesis ask for the same boxes again and again (each lift re-proves the exact identity)."""
    key = (id(plant), _box_key(box), float(Ts))
    hit = _LIFTS.get(key)
    if hit is not None and hit[0] is plant:
        return hit[1]
    lift = affine_lift(plant, box, Ts)
    if len(_LIFTS) > 256:
        _LIFTS.clear()
    _LIFTS[key] = (plant, lift)
    return lift


def _cover(plant, Ts, box, controller, *, counts=None, lift=None):
    lift = lift if lift is not None else cached_lift(plant, box, Ts)
    return cover_box(plant, Ts, box, controller, closed_loop=closed_loop_matrix, counts=counts, lift=lift)


# ------------------------------------------------------------------------------------------ rate search


def _descend(mset, res: LMIResult, lo: float) -> LMIResult:
    """Smallest rate in ``[lo, res.rate]`` at which the *same* variables still pass the NumPy re-check.

    The LMIs depend on ρ only through ``ρ·diag(P, G+Gᵀ-P)`` (QS: ``ρ·diag(P, P)``), so a solution at ρ with
    margin t stays valid a little below ρ; this finds how far by bisection on the re-check (no solver).
    """
    def ok(r):
        return r > 0 and recheck(res.method, mset, r, res.P, res.G, res.ell, res.lam).min() >= PUSH_TOL

    hi, a = res.rate, max(lo, 1e-9)
    if ok(a):
        hi = a
    else:
        for _ in range(40):
            mid = 0.5 * (a + hi)
            if ok(mid):
                hi = mid
            else:
                a = mid
            if hi - a < 1e-9 * hi:
                break
    if hi >= res.rate:
        return res
    slack = recheck(res.method, mset, hi, res.P, res.G, res.ell, res.lam)
    return dataclasses.replace(res, rate=float(hi), slack=slack,
                               solved_rate=float(res.solved_rate if res.solved_rate is not None else res.rate))


def best_certified_rate(mset: MatrixSet, *, method: str = "pdlf", tol: float = 1e-4, rate_max: float = 1.0,
                        margin: float = DEFAULT_MARGIN, start: LMIResult | None = None, max_solves: int = 14,
                        target: float | None = None, progress: Progress = None) -> dict:
    """Smallest certified rate ρ* (docs/methods.md §2.1 "decay-rate margin"), few solves.

    Parameters
    ----------
    mset : MatrixSet
    method, margin : as :func:`~studio.lmi.analysis.lyapunov_lmi`
    tol : float
        Stop when the bracket ``[lower, rate]`` is narrower.
    rate_max : float
        First rate tested (1: stability).
    start : LMIResult, optional
        A feasible solution on ``mset`` at ``rate_max`` (e.g. the refinement's), used instead of a first solve.
    max_solves : int
    target : float, optional
        A rate to beat (another design's): if the proven rate is above it, the first solve is at ``target``
        and, without a proof there, the search stops (``reason`` says so): this design cannot win.
    progress : callable, optional
        Receives a short status string after each solve.

    Returns
    -------
    dict
        ``{"rate", "result", "lower", "n_solves", "statuses", compile/solve/total times, "reason"}``.

    Notes
    -----
    After each proven rate the same variables are pushed down as far as the NumPy re-check allows
    (:func:`_descend`). The next rate tried lies 40 % of the way from the estimated LMI boundary to the
    proven rate (a proof just above the boundary descends to it): the estimate is the secant root of the
    solver margin ``t(ρ)`` through the two lowest solved rates, else (none, or outside the bracket
    ``[max_i ρ(A_i) or the largest rate without proof, smallest proven rate]``) ``ρ_s - 2 (ρ_s - ρ_d)``
    (solved at ρ_s, descended to ρ_d: near the boundary the optimal margin falls about half as fast as that
    of a fixed solution), else the bisection point. Each rate is solved with unit-scaled multipliers and,
    if Clarabel stalls with a margin just above zero, again unscaled (``scaling`` of
    :func:`~studio.lmi.analysis.lyapunov_lmi`): close to the boundary it proves some rates in one scaling
    only. When a failure closes the bracket, one last rate just below the proven one is tried. These rules
    were tuned on the eight rate searches of ``studio certify --synthesize`` (quarter car) and a 48-node
    cover: no rate worse than the previous bisection, 47 solves instead of 51 (and the later proposals of
    the synthesis race the first one, ``target``, instead of a full search).
    """
    lo = float(mset.spectral_radii().max())
    recs, pts = [], []  # pts: (solved rate, t, descended rate) of the proofs

    def test(r):
        res = lyapunov_lmi(mset, r, method=method, margin=margin, scaling="unit")
        recs.append(res.record)
        if mset.structured and res.record.accepted and res.t is not None and 0 < res.t < margin:
            # 'optimal' with a margin stalled just above zero: the same LMI with the multipliers unscaled
            # sometimes resolves it (measured; an 'optimal_inaccurate' one never was)
            res2 = lyapunov_lmi(mset, r, method=method, margin=margin, scaling="none")
            recs.append(res2.record)
            res = res2 if res2.feasible else res
        return res

    if (start is not None and start.feasible and start.method == method and start.rate == rate_max
            and start.t is not None):
        first = start
    else:
        first = test(rate_max)
    if not first.feasible:
        return _rate_out(None, None, max(lo, rate_max), recs, first.reason)
    best = _descend(mset, first, lo)
    pts.append((first.rate, first.t, best.rate))
    hi = best.rate
    if target is not None and lo < target < hi:
        res = test(target)
        if not res.feasible:
            return _rate_out(hi, best, target, recs, f"not searched below {hi:.6f}: no proof at the rate to beat, "
                                                     f"{target:.6f}")
        desc = _descend(mset, res, lo)
        pts.append((target, res.t, desc.rate))
        best, hi = desc, min(hi, desc.rate)
    polished = False
    while len(recs) < max_solves:
        w = hi - lo
        if w <= tol:
            # one last try just below the proven rate (a proof there descends further) when the bracket was
            # closed by a failure: near the boundary Clarabel's answers are not monotone in ρ
            if polished or lo <= float(mset.spectral_radii().max()):
                break
            polished = True
            res = test(hi - 0.3 * w)
            if res.feasible:
                desc = _descend(mset, res, lo)
                if desc.rate < hi:
                    best, hi = desc, desc.rate
            _say(progress, f"rate <= {round_up(hi)} ({len(recs)} solves)")
            break
        est = None
        low = sorted(pts)[:2]
        if len(low) == 2 and low[1][1] > low[0][1] > 0:
            (r1, t1, _), (r2, t2, _) = low
            est = r1 - t1 * (r2 - r1) / (t2 - t1)  # secant root of the margin t(ρ)
        rs, _, rd = low[0]
        if (est is None or not lo < est < hi) and rd < rs:
            # the solution at ρ_s, held fixed, keeps its margin down to ρ_d; near the boundary the optimal
            # margin falls about half as fast (measured on the quarter car): boundary near ρ_s - 2 (ρ_s - ρ_d)
            est = rs - 2.0 * (rs - rd)
        if est is None or not lo < est < hi:
            cand = lo + 0.5 * w
        else:
            cand = est + 0.4 * (hi - est)  # above the estimated boundary: likely proven, then descended
        cand = min(max(cand, lo + 0.05 * w), hi - 0.05 * w)
        res = test(cand)
        if res.feasible:
            desc = _descend(mset, res, lo)
            pts.append((cand, res.t, desc.rate))
            if desc.rate < hi:
                best, hi = desc, desc.rate
        else:
            lo = cand
        _say(progress, f"rate <= {round_up(hi)} ({len(recs)} solves)")
    return _rate_out(hi, best, lo, recs, "")


def _rate_out(rate, res, lower, recs, reason) -> dict:
    return {"rate": rate, "result": res, "lower": float(lower), **summarize(recs), "reason": reason}


# ---------------------------------------------------------------------------------------- refinement


def refine_counts(plant: SymbolicPlant, Ts: float, box: Box, controller: Controller, *, lift: Lift | None = None,
                  counts: Sequence[int] | None = None, method: str = "pdlf", rate: float = 1.0,
                  max_nodes: int = DEFAULT_MAX_NODES, max_steps: int = 4,
                  progress: Progress = None) -> tuple[Cover, LMIResult | None, list]:
    """Adaptive subdivision: add grid nodes along the φ whose curvature dominates the remainder.

    Tries the LMI at ``rate`` on the current cover; if it fails while every node is strictly inside the
    disk (so the remainder, not the nodes, is what stands in the way), the node count of the parameter
    with the largest weighted remainder share (``Cover.components['dim_scores']``) is raised by one, as
    long as the grid stays within ``max_nodes``. Returns ``(cover, result, history)``; ``result`` is the
    LMI at ``rate`` on the final cover (feasible or not).
    """
    lift = lift if lift is not None else cached_lift(plant, box, Ts)
    counts = list(counts) if counts is not None else [2] * lift.box.d
    history = []
    while True:
        cover = _cover(plant, Ts, box, controller, counts=counts, lift=lift)
        ms = cover.matrix_set()
        radius = float(ms.spectral_radii().max())
        if radius >= rate:
            history.append({"counts": list(counts), "nodes": ms.size, "max_node_radius": radius, "feasible": False,
                            "reason": f"a node matrix has spectral radius {radius:.6f} >= {rate}"})
            return cover, None, history
        res = lyapunov_lmi(ms, rate, method=method)
        history.append({"counts": list(counts), "nodes": ms.size, "max_node_radius": radius,
                        "feasible": bool(res.feasible), "t": res.t, "status": res.record.status,
                        "entry_max": cover.components["entry_max"], "time": res.record.total_time})
        _say(progress, f"refinement: {ms.size} nodes, LMI at rate {rate:g} "
                       f"{'proven' if res.feasible else 'not proven'}")
        if res.feasible or len(history) > max_steps:
            return cover, res, history
        scores = np.array(cover.components["dim_scores"], dtype=float)
        order = np.argsort(-scores)
        for j in order:
            trial = list(counts)
            trial[j] += 1
            if np.prod(trial) <= max_nodes and lift.box.widths[j] > 0:
                counts = trial
                break
        else:
            return cover, res, history


# -------------------------------------------------------------------------------------- honesty helpers


def physical_radius(plant: SymbolicPlant, Ts: float, box: Box, controller: Controller, *, k: int = 2,
                    drop_unit: int | bool = 0) -> dict:
    """Largest closed-loop spectral radius over a ``k``-point tensor grid of the *physical* box.

    ``drop_unit``: ignore that many eigenvalues within 1e-9 of z = 1 (the proven invariant directions, one
    per deflated direction; ``True`` counts as one). A necessary condition only (it proves nothing between
    the points); it tells an unstable physical corner from an unstable point of the φ-hull that no physical
    plant reaches.
    """
    def radius(th):
        Ac, Bc, C = plant.matrices(box.params(th))
        Ad, Bd = zoh(Ac, Bc, Ts)
        lam = drop_unit_eigenvalues(np.linalg.eigvals(closed_loop_matrix(Ad, Bd, C, controller)), drop_unit)
        return float(abs(lam).max()) if lam.size else 0.0

    axes = [np.linspace(lo, hi, k) if hi > lo else np.array([lo]) for lo, hi in zip(box.lo, box.hi)]
    worst, at = -1.0, None
    for th in itertools.product(*axes):
        r = radius(th)
        if r > worst:
            worst, at = r, dict(zip(box.names, map(float, th)))
    return {"grid": k, "max_spectral_radius": worst, "at": at, "nominal_radius": radius(box.nominal),
            "dropped_unit": int(drop_unit)}


def _mode_text(cover) -> str:
    k = cover.deflated.shape[1]
    if k == 1:
        head = "closed-loop eigenvalue z = 1 on the whole box: "
        where = "the offset line span(v)"
    else:
        head = f"closed-loop eigenvalue z = 1 ({k} times, semisimple) on the whole box: "
        tail = ", one per drive" if cover.deflated_per_drive else ""
        where = f"the invariant z = 1 subspace span(V0) ({k} offsets{tail})"
    return (
        head + cover.deflation_proof + ". No strict margin exists "
        f"for the full state; the certified rate applies to the motion relative to {where} "
        "(exact quotient by the invariant subspace: Ã = V⊥ᵀ A_cl V⊥). Remedy: measure a displacement "
        "(e.g. suspension deflection or body displacement) so that z = 1 is no longer an invariant zero, or "
        "drop the integrating disturbance estimator / leak it (d[k] = λ d[k-1] + ..., λ < 1)"
    )


# ------------------------------------------------------------------------------------------ γ search


def _coordinate_map(cover_from, cover_to) -> np.ndarray:
    """``S`` with ``x_from = S x_to`` between the certificate coordinates of two covers of one loop.

    Both covers use ``x' = R V⊥ᵀ T x`` (cover.py, step 5) with their own scaling T, deflation basis V⊥ and
    Lyapunov coordinates R. Without deflation ``S = R_f T_f T_t⁻¹ R_t⁻¹``. With deflated z = 1 directions
    (the same subspace in original coordinates for both, it is proven invariant for the loop) both maps have
    that kernel, span(V0), so ``V⊥_fᵀ T_f = S0 V⊥_tᵀ T_t`` with ``S0 = V⊥_fᵀ T_f T_t⁻¹ V⊥_t`` and ``S = R_f S0 R_t⁻¹``;
    the certificate matrices then satisfy ``Ã_from = S Ã_to S⁻¹`` for the same closed loop.
    """
    Tf, Tt = np.asarray(cover_from.scaling), np.asarray(cover_to.scaling)
    S0 = cover_from.basis.T @ ((Tf / Tt)[:, None] * cover_to.basis)
    return cover_from.lyapunov_transform @ S0 @ np.linalg.inv(cover_to.lyapunov_transform)


def _transfer(res: LMIResult, cover_from, cover_to, mset_to) -> LMIResult | None:
    """The solution ``res`` on ``cover_from`` moved to ``cover_to`` (a larger γ) and re-checked in NumPy.

    PDLF: ``P_i' = S⁻¹ P_i S⁻ᵀ``, ``G' = S⁻¹ G S⁻ᵀ``; QS: ``P' = Sᵀ P S`` (``S`` of :func:`_coordinate_map`),
    a congruence of every LMI block when both covers share the scaling T (then the remainder maps match
    too: ``S U_to = U_from``, ``Vr_to = Vr_from S``); the multipliers are kept and raised where the larger
    entry bounds of ``cover_to`` need it (side condition). Only the node matrices and bounds of the new
    cover differ, so a solution with margin carries over a little further in γ. Returns the re-checked
    result (slack >= :data:`PUSH_TOL` at every node), else None. No solver: the proof is the re-check.
    """
    if res.ell is None or cover_to.matrices.shape != cover_from.matrices.shape:
        return None
    S = _coordinate_map(cover_from, cover_to)
    Si = np.linalg.inv(S)
    if res.method == "pdlf":
        P = tuple(0.5 * (Si @ p @ Si.T + (Si @ p @ Si.T).T) for p in res.P)
        G = Si @ res.G @ Si.T
    else:
        P = tuple(0.5 * (S.T @ p @ S + (S.T @ p @ S).T) for p in res.P)
        G = None
    ell, lam = repair_side(res.method, mset_to, np.array(res.ell), np.array(res.lam))
    slack = recheck(res.method, mset_to, res.rate, P, G, ell, lam)
    if not np.all(np.isfinite(slack)) or slack.min() < PUSH_TOL:
        return None
    return dataclasses.replace(res, P=tuple(readonly(p) for p in P), G=None if G is None else readonly(G),
                               ell=readonly(ell), lam=readonly(lam), slack=readonly(slack))


def _gamma_search(plant, Ts, box, controller, *, lo, hi, counts, method, tol, deflated, solves, start=None,
                  max_solves: int = 12, progress: Progress = None):
    """Largest γ in ``(lo, hi]`` whose scaled box is certified stable (rate 1); ``lo`` is known certified.

    1. Bracket γ by the node spectral radii (no solver: a γ whose cover has a node with radius >= 1 cannot
       be certified), to a quarter of ``tol``.
    2. LMI at the top: ``hi`` itself if its nodes allow it, else below the node-radius limit, backing off
       geometrically (``(1 - 3/4 tol · 3^k)``) until a solve proves a γ; then up to two more solves aim at
       the boundary (after one proof: where the carried solution says, after two: below the secant root of
       the solver margin ``t(γ)``), else it bisects. (The LMI boundary lay 2-5 % below the node-radius
       limit on the quarter car, hence the first step.)
    3. After each proof (and from ``start``, a feasible rate-1 solution at ``lo``, unless the cap was
       proven at once), the solution is carried up in γ without a solver (:func:`_transfer`, bisection on
       the NumPy re-check).

    Stops when ``upper - gamma <= tol · gamma``. Returns ``(gamma, cover, result, info)``; ``gamma`` None if
    no γ > lo was certified. ``start`` is ``(cover, result)`` at ``lo``.
    """
    covers: dict = {}

    def cover_at(g):
        g = float(g)
        if g not in covers:
            try:
                cg = _cover(plant, Ts, box.scaled(g), controller, counts=counts)
            except (IntervalUnsupported, StudioError):
                cg = None
            if cg is not None and cg.deflated.shape[1] != deflated:
                cg = None
            covers[g] = (cg, None if cg is None else cg.matrix_set())
        return covers[g]

    def radius_ok(g):
        cg, ms = cover_at(g)
        return cg is not None and float(ms.spectral_radii().max()) < 1.0

    # 1. bracket by the node radii (cheap)
    a, b = lo, hi
    top_ok = radius_ok(b)
    if not top_ok:
        for _ in range(24):
            mid = 0.5 * (a + b)
            if radius_ok(mid):
                a = mid
            else:
                b = mid
            if b - a <= 0.25 * tol * max(a, 1e-3):
                break
        eig_limit = a
    else:
        eig_limit = b
    info = {"node_radius_limit": eig_limit, "capped": False}  # the cover nodes leave the unit disk beyond it
    if eig_limit <= lo:
        return None, None, None, info
    # 2./3. LMI from the top, solutions carried up in γ
    best = None  # (γ, cover, result, solved γ)
    g_lo, g_hi = lo, (hi if top_ok else b)
    solved: list = []  # (γ, t) of proven solves

    def carry(g0, c0, r0):
        """Push a proof at g0 up towards g_hi by bisection on the re-check; returns the best (γ, cover, res)."""
        out = (g0, c0, r0)
        a_, b_ = g0, g_hi
        first = top_ok and g_hi == hi and not solves  # the cap itself first, unless it was solved already
        for _ in range(10):
            if b_ - a_ <= 0.125 * tol * max(a_, 1e-3):
                break
            mid = b_ if first else 0.5 * (a_ + b_)
            first = False
            cg, ms = cover_at(mid)
            moved = None if cg is None else _transfer(r0, c0, cg, ms)
            if moved is not None:
                out, a_ = (mid, cg, moved), mid
                if mid >= g_hi:
                    break
            else:
                b_ = mid
        return out

    def solve_at(g):
        cg, ms = cover_at(g)
        res = None
        if cg is not None:
            res = lyapunov_lmi(ms, 1.0, method=method, scaling="unit")
            solves.append(res.record)
        return cg, (res if res is not None and res.feasible else None)

    if top_ok:  # the cap first: nothing above it is asked for, and one solve there settles it
        cg, res = solve_at(hi)
        if res is not None:
            solved.append((hi, res.t))
            best, g_lo = (hi, cg, res, hi), hi
        else:
            g_hi = hi
    if start is not None and 0 < lo < g_hi and best is None:
        c0, r0 = start
        g, cg, rg = carry(lo, c0, r0)
        if g > lo:
            best, g_lo = (g, cg, rg, lo), g
    top, k = eig_limit, 0
    after = 0  # solves since the first proof by the solver

    def width_ok():
        # the bracket is narrow enough; up to two more solves after the first proof are tried unless it is
        # already very narrow, since the first proof sits a backing-off step below the boundary
        need = tol if (after >= 2 or not solved) else 0.125 * tol
        return g_hi - g_lo <= need * max(g_lo, 1e-3)

    while not width_ok() and len(solves) < max_solves:
        w = g_hi - g_lo
        g = None
        if not solved:  # from the top of the node-radius bracket downwards
            g = top * (1 - 0.75 * tol * 3 ** k)
            k += 1
        elif len(solved) >= 2:
            (g1, t1), (g2, t2) = sorted(solved)[-2:]
            if t1 > t2 > 0:
                est = g2 + t2 * (g2 - g1) / (t1 - t2)  # secant root of the margin t(γ)
                if g_lo < est < g_hi:
                    g = g_lo + 0.75 * (est - g_lo)  # t falls faster near the end: aim below the root
        elif best is not None and best[3] < best[0]:
            # one proof, carried from γ_s to γ_c: the fixed solution loses its margin about twice as fast as
            # the optimal one (measured on the quarter car), so the boundary lies near γ_s + 2 (γ_c - γ_s);
            # aim below it
            g = best[3] + 1.5 * (best[0] - best[3])
        if g is None or not g_lo < g < g_hi:
            g = g_lo + 0.5 * w
        g = min(max(g, g_lo + 0.02 * w), g_hi - 0.02 * w)
        if g < 1e-3:
            break
        if solved:
            after += 1
        cg, res = solve_at(g)
        if res is not None:
            solved.append((g, res.t))
            gc, cc, rc = carry(g, cg, res)
            if best is None or gc > best[0]:
                best = (gc, cc, rc, g)
            g_lo = max(g_lo, gc)
        else:
            g_hi = min(g_hi, g)
        _say(progress, f"gamma >= {round_down(g_lo)}, < {round_up(g_hi, 4)} ({len(solves)} solves)")
    if best is None:
        return None, None, None, info
    info["capped"] = bool(best[0] >= hi)
    info["upper"] = float(g_hi) if g_hi > best[0] else None
    info["solved_gamma"] = float(best[3])
    return best[0], best[1], best[2], info


# ----------------------------------------------------------------------------------------- controller


def certify_controller(
    plant: SymbolicPlant,
    Ts: float,
    box: Box,
    controller: Controller,
    *,
    method: str = "pdlf",
    counts: Sequence[int] | None = None,
    gamma_max: float = 2.0,
    gamma_tol: float = 0.05,
    rate_tol: float = 1e-4,
    find_gamma: bool = True,
    max_nodes: int = DEFAULT_MAX_NODES,
    rate_target: float | None = None,
    target_strict: bool = True,
    progress: Progress = None,
) -> dict:
    """Certify one controller; returns the certificate entry (JSON-able dict) of :mod:`studio.certificate`.

    Keys: ``strict`` (spectral radius < 1 proven for the whole box, for the full state), ``rate`` (the
    certified ρ* over the box, or None), ``complement_rate`` (ρ* of the deflated loop if a unit-circle
    mode was removed), ``gamma`` (γ*, or None), ``argument``, ``unit_circle_mode``, ``proofs`` (checkable
    records), ``scope`` (full state, or the motion relative to a proven z = 1 mode), ``nodes`` (the cover
    used), ``physical`` (radius on the physical corners and at the nominal point), ``refinement``,
    ``rate_search``, ``gamma_search``, ``why_no_rate``, ``timing`` (seconds per phase and the SDP totals:
    solves, fresh compiles, cvxpy compile and Clarabel solve time).

    ``progress`` (optional) receives short status strings (refinement, rate, γ) as the searches go.
    ``rate_target`` (optional): the rate of a competing design (``target_strict``: a full-state rate, else
    a rate off a deflated z = 1 mode); if this one cannot be proven below it in the same scope
    (:func:`best_certified_rate`, ``target``), the searches stop early and the γ search is skipped
    (``gamma_search.skipped``): this design cannot be chosen (a full-state rate always beats a deflated one).
    """
    if method not in METHODS:
        raise ProblemError(f"unknown LMI method {method!r}; expected one of {METHODS}")
    t0 = time.perf_counter()
    out: dict = {"kind": controller.kind, "method": method, "argument": ARGUMENT}
    recs: list = []
    timing: dict = {}
    try:
        lift = cached_lift(plant, box, Ts)
        cover, res1, history = refine_counts(plant, Ts, box, controller, lift=lift, counts=counts, method=method,
                                             max_nodes=max_nodes, progress=progress)
    except IntervalUnsupported as exc:
        out.update(strict=False, rate=None, complement_rate=None, gamma=None, proofs=[],
                   argument=f"no sound cover of the box could be built: {exc}",
                   why_no_rate=f"no sound cover of the box could be built: {exc}")
        # the checker words its reason from these radii (it never prints why_no_rate)
        out["physical"] = physical_radius(plant, Ts, box, controller)
        return out
    if res1 is not None:
        recs.append(res1.record)
    timing["refinement"] = time.perf_counter() - t0
    n_deflated = cover.deflated.shape[1]
    deflated = n_deflated > 0
    ms = cover.matrix_set()
    radii = ms.spectral_radii()
    worst = int(np.argmax(radii))
    out["nodes"] = {
        "count": int(ms.size),
        "counts": list(cover.counts),
        "max_spectral_radius": float(radii.max()),
        "argmax_phi": dict(zip(cover.lift.basis, map(float, cover.nodes[worst]))),
        "max_full_spectral_radius": float(max(abs(np.linalg.eigvals(A)).max() for A in cover.full_matrices)),
        "entry_max": cover.components["entry_max"],
        "delta_norm_max": cover.components["delta_norm_max"],
    }
    out["physical"] = physical_radius(plant, Ts, box, controller, drop_unit=n_deflated)
    out["refinement"] = history
    out["unit_circle_mode"] = _mode_text(cover) if deflated else None
    proofs = []
    rate = None
    scope = cover.scope
    out["scope"] = scope
    t1 = time.perf_counter()
    if rate_target is not None and not deflated and not target_strict:
        rate_target = None  # a full-state rate beats any rate off z = 1: nothing to race
    if res1 is not None and res1.feasible:
        rr = best_certified_rate(ms, method=method, tol=rate_tol, rate_max=1.0, start=res1, target=rate_target,
                                 progress=progress)
        out["rate_search"] = {k: v for k, v in rr.items() if k != "result"}
        out["rate_search"]["reused_refinement_solve"] = True
        rate = rr["rate"]
        if rate is not None:
            proofs.append(proof_record(cover, rr["result"], gamma=1.0,
                                       claim=f"every eigenvalue of {scope} has modulus < rate, for every point "
                                             f"of the box"))
    timing["rate"] = time.perf_counter() - t1
    gamma = None
    t2 = time.perf_counter()
    loses = rate_target is not None and (rate is None or rate > rate_target)
    nominal = out["physical"]["nominal_radius"]
    if find_gamma and loses:
        out["gamma_search"] = {"skipped": f"not searched: the rate {rate} does not beat the rate to beat "
                                          f"{rate_target:.6f}"}
    elif find_gamma and rate is None and reaches_unit_circle(nominal):
        # every scaled box contains the nominal point, whose loop has no decay margin: no γ > 0 is certifiable
        out["gamma_search"] = {"skipped": f"not searched: the loop {'of ' + scope + ' ' if deflated else ''}has "
                                          f"spectral radius {nominal:.12f} at the nominal point, which every scaled "
                                          f"box contains (within {UNIT_TOL:g} of 1 or above: no decay margin)"}
    elif find_gamma:
        solves: list = []
        if rate is not None:
            g, cg, rg, info = _gamma_search(plant, Ts, box, controller, lo=1.0, hi=gamma_max, counts=cover.counts,
                                            method=method, tol=gamma_tol, deflated=cover.deflated.shape[1],
                                            solves=solves, start=(cover, res1), progress=progress)
            gamma = g if g is not None else 1.0
        else:
            g, cg, rg, info = _gamma_search(plant, Ts, box, controller, lo=0.0, hi=1.0, counts=None, method=method,
                                            tol=gamma_tol, deflated=cover.deflated.shape[1], solves=solves,
                                            progress=progress)
            gamma = g
        if g is not None:
            proofs.append(proof_record(cg, rg, gamma=g, solved_gamma=info.get("solved_gamma"),
                                       claim=f"every eigenvalue of {scope} has modulus < rate = 1, "
                                             f"for every point of the box scaled by gamma"))
        recs.extend(solves)
        s = summarize(solves)
        out["gamma_search"] = {**info, "n_solves": s["n_solves"], "statuses": s["statuses"],
                               "total_time": s["total_time"]}
    timing["gamma"] = time.perf_counter() - t2
    out["strict"] = bool(rate is not None and not deflated)
    out["rate"] = float(rate) if (rate is not None and not deflated) else None
    out["complement_rate"] = float(rate) if (rate is not None and deflated) else None
    out["gamma"] = gamma
    out["proofs"] = proofs
    if rate is None:
        out["why_no_rate"] = _why_no_rate(cover, res1, history, out["physical"])
        if gamma is None and reaches_unit_circle(nominal):
            what = (f"unstable already at the nominal point (spectral radius {nominal:.6f})"
                    if nominal > 1.0 + UNIT_TOL else
                    "not strictly stable already at the nominal point (spectral radius 1, eigenvalue on the unit "
                    "circle)")
            out["why_no_rate"] += f"; the loop is {what}, so no box of any size is certified"
    s = summarize(recs)
    keys = ("n_solves", "n_compiles", "compile_time", "solve_time", "iterations")
    sdp = {k: s[k] + (out.get("rate_search") or {}).get(k, 0) for k in keys}
    out["timing"] = {"total": time.perf_counter() - t0, **timing, "sdp": sdp}
    shown = "-" if rate is None else round_up(rate)
    _say(progress, f"done: rate {shown}, gamma {'-' if gamma is None else round_down(gamma)} "
                   f"({sdp['n_solves']} SDPs, {out['timing']['total']:.1f} s)")
    return out


def _why_no_rate(cover, res, history, phys) -> str:
    ms = cover.matrix_set()
    radii = ms.spectral_radii()
    k = cover.deflated.shape[1]
    scope = "" if not k else "of the motion relative to the z = 1 line " if k == 1 else f"of {cover.scope} "
    if reaches_unit_circle(radii.max()):
        i = int(np.argmax(radii))
        ph = dict(zip(cover.lift.basis, np.round(cover.nodes[i], 4).tolist()))
        rho = phys["max_spectral_radius"]
        if reaches_unit_circle(rho):
            what = (f"is unstable at a physical point of the box, spectral radius {rho:.6f}" if rho > 1.0 + UNIT_TOL
                    else "is not strictly stable at a physical point of the box: spectral radius 1 (eigenvalue on "
                         "the unit circle)")
            return (f"no certificate with rate < 1 on the whole box is possible: the loop {scope}{what} at "
                    f"{phys['at']} (the cover node phi = {ph} has {radii.max():.6f})")
        return (f"no certificate with rate < 1 on the whole box from this cover: the node phi = {ph} of the phi-box "
                f"(the interval hull of the physical box in the lifted ratios) has spectral radius {radii.max():.6f} "
                f">= 1, although the physical corners reach only {phys['max_spectral_radius']:.6f}; that node is "
                f"not a physical plant, so a cover on the physical box itself would be needed")
    last = history[-1] if history else {}
    return (f"no certificate with rate < 1 on the whole box within the node budget: every node is inside the unit "
            f"disk (largest radius {radii.max():.6f}, margin {1 - radii.max():.2e}) but the LMI with the remainder "
            f"(entry bounds up to {cover.components['entry_max']:.3g}) is not feasible on the grid "
            f"{list(cover.counts)} "
            f"({ms.size} nodes; solver status {last.get('status')!r}, margin t = {last.get('t')}); refining further "
            f"exceeds the node budget")


def controller_record(K: Controller) -> dict:
    """The controller matrices and design data stored in the certificate (how to rebuild the loop):
    :meth:`studio.certificate.ControllerData.of`."""
    return ControllerData.of(K).to_json()


# ---------------------------------------------------------------------------------- several controllers

_JOBS: dict = {}
"""Jobs of the running :func:`certify_controllers` call, set before the workers fork (they inherit it)."""
_WORKER: dict = {"queue": None, "active": False}


def _worker_init(q):
    _WORKER["queue"] = q
    _WORKER["active"] = True


def _worker_run(names, extra=None):
    out = []
    q = _WORKER["queue"]
    for name in names:
        plant, Ts, box, controller, opts = _JOBS[name]
        prog = None if q is None else (lambda msg, name=name: q.put((name, msg)))
        more = (extra or {}).get(name, {})
        out.append((name, certify_controller(plant, Ts, box, controller, progress=prog, **{**opts, **more})))
    return out


def _tasks(controllers: Mapping, names: list) -> list:
    """One controller per worker task, the dearest first (the pool hands out the rest as workers free up).

    The cost of a certificate grows with the closed-loop order ``n + nc`` (the LMI blocks are
    ``3 (n + nc)`` wide, a Clarabel iteration costs about the cube of their size: 0.2 s per SDP for the
    direct law against 0.6 s for the estimator and observer laws of the quarter car), so those go first.
    """
    order = sorted(names, key=lambda name: -np.shape(controllers[name].Ak)[0])
    return [[name] for name in order]


def _precompile_shapes(plant, Ts, box, controllers: Mapping, method: str) -> None:
    """Compile the LMI problem of each controller size once, here, before the workers fork (they inherit
    it): one canonicalisation per shape for the whole run instead of one per shape and worker."""
    seen = set()
    for K in controllers.values():
        key = (np.shape(K.Ak), np.shape(K.Dk))
        if key in seen:
            continue
        seen.add(key)
        try:
            precompile(_cover(plant, Ts, box, K).matrix_set(), method=method)
        except (IntervalUnsupported, StudioError):
            continue  # the worker will say why


def _resolve_workers(workers, n_jobs: int) -> int:
    if workers is None:
        workers = available_workers()
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ProblemError(f"workers must be a positive integer (processes) or None (one per core), got {workers!r}")
    if _WORKER["active"] or "fork" not in multiprocessing.get_all_start_methods():
        return 1  # no nested pools; without fork the plant would have to be pickled and imports redone
    return max(1, min(workers, n_jobs))


def certify_controllers(plant: SymbolicPlant, Ts: float, box: Box, controllers: Mapping[str, Controller], *,
                        workers: int | None = None, progress: Progress = None, job_opts: Mapping | None = None,
                        after: Mapping | None = None, **opts: object) -> dict:
    """Certify several controllers of one plant and box, in parallel processes (one per core by default).

    Parameters
    ----------
    plant : SymbolicPlant; Ts : float; box : Box
    controllers : mapping name -> Controller
    workers : int or None
        Processes (None: the idle cores, :func:`available_workers`, at most one per controller; 1: in this
        process). Forked, so the plant, the controllers and the compiled LMI problems are inherited rather
        than pickled; only the entries (plain dicts) travel back.
    progress : callable, optional
        Receives ``"<name>: <status>"`` strings (from the workers too).
    job_opts : mapping name -> dict, optional
        Options of single controllers (e.g. ``rate_target``), on top of ``opts``.
    after : mapping name -> (leader name, callable), optional
        Controllers that wait for another one's entry: ``callable(leader_entry)`` returns their extra options
        (e.g. the leader's rate as ``rate_target``). Each starts as soon as its leader is done, while the
        other controllers keep the remaining workers busy.
    **opts
        Keyword options of :func:`certify_controller`.

    Returns
    -------
    dict
        name -> certificate entry of :func:`certify_controller`, in the order of ``controllers``.
    """
    names = list(controllers)
    after = dict(after or {})
    for name, (leader, _) in after.items():
        if name not in controllers or leader not in controllers or leader in after:
            raise ValueError(f"certify_controllers: {name!r} waits for {leader!r}, which is not a leading controller")

    def extra(name, entries):
        base = dict((job_opts or {}).get(name, {}))
        if name in after:
            leader, fn = after[name]
            base.update(fn(entries[leader]))
        return base

    n = _resolve_workers(workers, len(names))
    if n <= 1:
        out = {}
        for name in [nm for nm in names if nm not in after] + [nm for nm in names if nm in after]:
            prog = None if progress is None else (lambda msg, name=name: progress(f"{name}: {msg}"))
            out[name] = certify_controller(plant, Ts, box, controllers[name], progress=prog,
                                           **{**opts, **extra(name, out)})
        return {name: out[name] for name in names}
    _precompile_shapes(plant, Ts, box, controllers, opts.get("method", "pdlf"))
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue() if progress is not None else None
    _JOBS.clear()
    _JOBS.update({name: (plant, Ts, box, controllers[name], opts) for name in names})
    results: dict = {}

    def drain():
        while q is not None:
            try:
                name, msg = q.get_nowait()
            except queue_mod.Empty:
                return
            progress(f"{name}: {msg}")

    try:
        with ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_worker_init, initargs=(q,)) as pool:
            # at most one task per worker in flight, so that a follower whose leader is done goes next
            # instead of queueing behind every leader; leaders with followers first (they start a chain)
            leads = {after[nm][0] for nm in after}
            ready = _tasks(controllers, [nm for nm in names if nm not in after])
            ready.sort(key=lambda task: task[0] not in leads)  # stable: dearest first within each group
            pending: set = set()
            while ready or pending:
                while ready and len(pending) < n:
                    task = ready.pop(0)
                    pending.add(pool.submit(_worker_run, task, {nm: extra(nm, results) for nm in task}))
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                drain()
                for fut in done:
                    finished = dict(fut.result())
                    results.update(finished)
                    ready[:0] = _tasks(controllers, [nm for nm in names if nm in after and after[nm][0] in finished])
        if q is not None:
            time.sleep(0.05)  # let the workers' queue feeders flush the last messages
            drain()
    finally:
        _JOBS.clear()
    return {name: results[name] for name in names}
