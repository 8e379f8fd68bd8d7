"""Certify the paper's controllers over a problem's parameter box (stage *certify*, solver side).

For each controller: the sound cover of :mod:`studio.cover` (affine lift, grid, entrywise remainder
bounds, exact deflation of a proven unit-circle mode), refined per parameter where the remainder is what
stands in the way (:func:`refine_counts`), the PDLF (or QS) multiplier LMIs of :mod:`studio.lmi.analysis`,
the best certified rate ρ* (bisection with secant steps and a solver-free descent,
:func:`best_certified_rate`) and the parameter margin γ* (largest scaling of the box about the nominal point whose whole continuum is
certified stable). Everything needed to re-check the result without a solver goes into the certificate
(:mod:`studio.certificate`). Where nothing can be proven the entry says why, with the numbers.
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import numpy as np

from ..box import Box
from ..certificate import CHECK_TOL
from ..cover import ARGUMENT, affine_lift, cover_box
from ..errors import IntervalUnsupported, StudioError
from ..loop import closed_loop_matrix
from .analysis import DEFAULT_MARGIN, LMIResult, lyapunov_lmi, recheck

__all__ = [
    "certify_controller",
    "proof_record",
    "refine_counts",
    "best_certified_rate",
    "physical_radius",
    "controller_record",
]

DEFAULT_MAX_NODES = 64
"""Node budget of the adaptive refinement in the default certificate (each node adds one LMI block)."""


def proof_record(cover, res: LMIResult, *, gamma: float, claim: str) -> dict:
    """One checkable proof: the set, the matrices, the Lyapunov data and multipliers, the solver evidence."""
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
                   "solved_rate": float(res.solved_rate if res.solved_rate is not None else res.rate)},
        "argument": ARGUMENT,
    }


# ------------------------------------------------------------------------------------------ rate search


def _descend(mset, res: LMIResult, lo: float) -> LMIResult:
    """Smallest rate in ``[lo, res.rate]`` at which the *same* variables still pass the NumPy re-check.

    The LMIs depend on ρ only through ``ρ·diag(P, G+Gᵀ-P)`` (QS: ``ρ·diag(P, P)``), so a solution at ρ with
    margin t stays valid a little below ρ; this finds how far by bisection on the re-check (no solver).
    """
    def ok(r):  # 10 x the checker's tolerance, so an independent re-check agrees
        return r > 0 and recheck(res.method, mset, r, res.P, res.G, res.ell, res.lam).min() >= 10 * CHECK_TOL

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


def best_certified_rate(mset, *, method: str = "pdlf", tol: float = 1e-4, rate_max: float = 1.0,
              margin: float = DEFAULT_MARGIN) -> dict:
    """Smallest certified rate ρ* (methods.md §2.1 "decay-rate margin"), few solves.

    Starts at ``rate_max``; after each proven rate the same variables are pushed down as far as the
    NumPy re-check allows (:func:`_descend`); the next rate tried is the secant estimate of where the
    solver margin t reaches zero (two proven rates), else the bisection point, kept inside the bracket
    ``[max_i ρ(A_i), proven]``. Returns ``{"rate", "result", "lower", "n_solves", "statuses", times}``.
    """
    lo = float(mset.spectral_radii().max())
    recs, pts = [], []

    def test(r):
        res = lyapunov_lmi(mset, r, method=method, margin=margin)
        recs.append(res.record)
        if res.feasible:
            pts.append((r, res.t))
        return res

    best = test(rate_max)
    if not best.feasible:
        return _rate_out(None, None, max(lo, rate_max), recs, best.reason)
    best = _descend(mset, best, lo)
    hi = best.rate
    while hi - lo > tol and len(recs) < 14:
        cand = 0.5 * (lo + hi)
        (r1, t1), rest = sorted(pts)[0], sorted(pts)[1:]
        if rest and rest[0][1] > t1 > 0:
            r2, t2 = rest[0]
            est = r1 - t1 * (r2 - r1) / (t2 - t1)  # secant root of the margin t(ρ)
            cand = est + 0.25 * (hi - est) if est < hi else cand
        elif len(recs) == 1 and t1 > 0:
            cand = r1 - 1.5 * t1  # first step: the margin falls about 1:1 with ρ in these coordinates
        cand = min(max(cand, lo + 0.05 * (hi - lo)), hi - 0.05 * (hi - lo))
        res = test(cand)
        if res.feasible:
            best = _descend(mset, res, lo)
            hi = best.rate
        else:
            lo = cand
    return _rate_out(hi, best, lo, recs, "")


def _rate_out(rate, res, lower, recs, reason) -> dict:
    return {
        "rate": rate,
        "result": res,
        "lower": float(lower),
        "n_solves": len(recs),
        "statuses": sorted({r.status for r in recs}),
        "compile_time": float(sum(r.compile_time for r in recs)),
        "solve_time": float(sum(r.solve_time for r in recs)),
        "total_time": float(sum(r.total_time for r in recs)),
        "reason": reason,
    }


# ---------------------------------------------------------------------------------------- refinement


def refine_counts(plant, Ts, box, controller, *, lift=None, counts=None, method="pdlf", rate=1.0,
                  max_nodes: int = DEFAULT_MAX_NODES, max_steps: int = 4):
    """Adaptive subdivision: add grid nodes along the φ whose curvature dominates the remainder.

    Tries the LMI at ``rate`` on the current cover; if it fails while every node is strictly inside the
    disk (so the remainder, not the nodes, is what stands in the way), the node count of the parameter
    with the largest weighted remainder share (``Cover.components['dim_scores']``) is raised by one, as
    long as the grid stays within ``max_nodes``. Returns ``(cover, result, history)``; ``result`` is the
    LMI at ``rate`` on the final cover (feasible or not).
    """
    lift = lift if lift is not None else affine_lift(plant, box, Ts)
    counts = list(counts) if counts is not None else [2] * lift.box.d
    history = []
    while True:
        cover = cover_box(plant, Ts, box, controller, closed_loop=closed_loop_matrix, counts=counts, lift=lift)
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


def physical_radius(plant, Ts, box: Box, controller, *, k: int = 2, drop_unit: bool = False) -> dict:
    """Largest closed-loop spectral radius over a ``k``-point tensor grid of the *physical* box.

    ``drop_unit``: ignore one eigenvalue within 1e-9 of z = 1 (the proven invariant mode). A necessary
    condition only (it proves nothing between the points); it tells an unstable physical corner from an
    unstable point of the φ-hull that no physical plant reaches.
    """
    from ..discretize import zoh

    def radius(th):
        Ac, Bc, C = plant.matrices(box.params(th))
        Ad, Bd = zoh(Ac, Bc, Ts)
        lam = np.linalg.eigvals(closed_loop_matrix(Ad, Bd, C, controller))
        if drop_unit and lam.size:
            j = int(np.argmin(abs(lam - 1.0)))
            if abs(lam[j] - 1.0) < 1e-9:
                lam = np.delete(lam, j)
        return float(abs(lam).max()) if lam.size else 0.0

    axes = [np.linspace(lo, hi, k) if hi > lo else np.array([lo]) for lo, hi in zip(box.lo, box.hi)]
    worst, at = -1.0, None
    for th in itertools.product(*axes):
        r = radius(th)
        if r > worst:
            worst, at = r, dict(zip(box.names, map(float, th)))
    return {"grid": k, "max_spectral_radius": worst, "at": at, "nominal_radius": radius(box.nominal)}


def _mode_text(cover) -> str:
    return (
        "closed-loop eigenvalue z = 1 on the whole box: " + cover.deflation_proof + ". No strict margin exists "
        "for the full state; the certified rate applies to the motion relative to the offset line span(v) "
        "(exact quotient by the invariant subspace: Ã = V⊥ᵀ A_cl V⊥). Remedy: measure a displacement "
        "(e.g. suspension deflection or body displacement) so that z = 1 is no longer an invariant zero, or "
        "drop the integrating disturbance estimator / leak it (d[k] = λ d[k-1] + ..., λ < 1)"
    )


# ------------------------------------------------------------------------------------------ γ search


def _gamma_search(plant, Ts, box, controller, *, lo, hi, counts, method, tol, deflated, solves):
    """Largest γ in ``(lo, hi]`` whose scaled box is certified stable (rate 1); ``lo`` is known certified.

    First brackets γ by the node spectral radii alone (no solver: a γ whose cover has a node with radius
    >= 1 cannot be certified), then bisects with the LMI. Returns ``(gamma, cover, result, info)``;
    ``gamma`` None if no γ > lo was certified.
    """
    def cover_at(g):
        try:
            lg = affine_lift(plant, box.scaled(g), Ts)
            cg = cover_box(plant, Ts, box.scaled(g), controller, closed_loop=closed_loop_matrix, counts=counts,
                           lift=lg)
        except (IntervalUnsupported, StudioError):
            return None
        if cg.deflated.shape[1] != deflated:
            return None
        return cg

    def radius_ok(g):
        cg = cover_at(g)
        return cg is not None and float(cg.matrix_set().spectral_radii().max()) < 1.0

    # 1. bracket by the node radii (cheap)
    a, b = lo, hi
    if not radius_ok(b):
        for _ in range(12):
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
    # 2. LMI bisection in (lo, eig_limit]
    best = None
    g_lo, g_hi = lo, eig_limit
    if g_hi <= lo:
        return None, None, None, info
    g = g_hi
    while True:
        cg = cover_at(g)
        res = None
        if cg is not None:
            res = lyapunov_lmi(cg.matrix_set(), 1.0, method=method)
            solves.append(res.record)
        if res is not None and res.feasible:
            best = (g, cg, res)
            g_lo = g
        else:
            g_hi = g
        if g_hi - g_lo <= tol * max(g_lo, 1e-3) or len(solves) > 40:
            break
        g = 0.5 * (g_lo + g_hi) if (g_lo > 0 or best is not None) else g_hi / 2
        if g < 1e-3:
            break
    if best is None:
        return None, None, None, info
    info["capped"] = bool(best[0] >= hi)
    info["upper"] = float(g_hi) if g_hi > best[0] else None
    return best[0], best[1], best[2], info


# ----------------------------------------------------------------------------------------- controller


def certify_controller(
    plant,
    Ts: float,
    box: Box,
    controller,
    *,
    method: str = "pdlf",
    counts=None,
    gamma_max: float = 2.0,
    gamma_tol: float = 0.05,
    rate_tol: float = 1e-4,
    find_gamma: bool = True,
    max_nodes: int = DEFAULT_MAX_NODES,
) -> dict:
    """Certify one controller; returns the certificate entry (JSON-able dict) of :mod:`studio.certificate`.

    Keys: ``strict`` (spectral radius < 1 proven for the whole box, for the full state), ``rate`` (the
    certified ρ* over the box, or None), ``complement_rate`` (ρ* of the deflated loop if a unit-circle
    mode was removed), ``gamma`` (γ*, or None), ``argument``, ``unit_circle_mode``, ``proofs`` (checkable
    records), ``scope`` (full state, or the motion relative to a proven z = 1 mode), ``nodes`` (the cover
    used), ``physical`` (radius on the physical corners and at the nominal point), ``refinement``,
    ``rate_search``, ``gamma_search``, ``why_no_rate``, ``timing``.
    """
    t0 = time.perf_counter()
    out: dict = {"kind": controller.kind, "method": method, "argument": ARGUMENT}
    try:
        lift = affine_lift(plant, box, Ts)
        cover, res1, history = refine_counts(plant, Ts, box, controller, lift=lift, counts=counts, method=method,
                                             max_nodes=max_nodes)
    except IntervalUnsupported as exc:
        out.update(strict=False, rate=None, complement_rate=None, gamma=None, proofs=[],
                   argument=f"no sound cover of the box could be built: {exc}",
                   why_no_rate=f"no sound cover of the box could be built: {exc}")
        return out
    deflated = cover.deflated.shape[1] > 0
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
    out["physical"] = physical_radius(plant, Ts, box, controller, drop_unit=deflated)
    out["refinement"] = history
    out["unit_circle_mode"] = _mode_text(cover) if deflated else None
    proofs = []
    rate = None
    scope = "the motion relative to the invariant z = 1 line" if deflated else "the full closed-loop state"
    out["scope"] = scope
    if res1 is not None and res1.feasible:
        rr = best_certified_rate(ms, method=method, tol=rate_tol, rate_max=1.0)
        out["rate_search"] = {k: v for k, v in rr.items() if k != "result"}
        rate = rr["rate"]
        if rate is not None:
            proofs.append(proof_record(cover, rr["result"], gamma=1.0,
                                       claim=f"every eigenvalue of {scope} has modulus < rate, for every point of the box"))
    gamma = None
    if find_gamma:
        solves: list = []
        if rate is not None:
            g, cg, rg, info = _gamma_search(plant, Ts, box, controller, lo=1.0, hi=gamma_max, counts=cover.counts,
                                            method=method, tol=gamma_tol, deflated=cover.deflated.shape[1],
                                            solves=solves)
            gamma = g if g is not None else 1.0
        else:
            g, cg, rg, info = _gamma_search(plant, Ts, box, controller, lo=0.0, hi=1.0, counts=None, method=method,
                                            tol=gamma_tol, deflated=cover.deflated.shape[1], solves=solves)
            gamma = g
        if g is not None:
            proofs.append(proof_record(cg, rg, gamma=g, claim=f"every eigenvalue of {scope} has modulus < rate = 1, "
                                                              f"for every point of the box scaled by gamma"))
        out["gamma_search"] = {**info, "n_solves": len(solves), "statuses": sorted({r.status for r in solves}),
                               "total_time": float(sum(r.total_time for r in solves))}
    out["strict"] = bool(rate is not None and not deflated)
    out["rate"] = float(rate) if (rate is not None and not deflated) else None
    out["complement_rate"] = float(rate) if (rate is not None and deflated) else None
    out["gamma"] = gamma
    out["proofs"] = proofs
    if rate is None:
        out["why_no_rate"] = _why_no_rate(cover, res1, history, out["physical"], deflated)
        if gamma is None and out["physical"]["nominal_radius"] >= 1.0:
            out["why_no_rate"] += (f"; the loop is not even stable at the nominal point (spectral radius "
                                   f"{out['physical']['nominal_radius']:.6f}), so no box of any size is certified")
    out["timing"] = {"total": time.perf_counter() - t0}
    return out


def _why_no_rate(cover, res, history, phys, deflated) -> str:
    ms = cover.matrix_set()
    radii = ms.spectral_radii()
    scope = "of the motion relative to the z = 1 line " if deflated else ""
    if radii.max() >= 1.0:
        i = int(np.argmax(radii))
        ph = dict(zip(cover.lift.basis, np.round(cover.nodes[i], 4).tolist()))
        if phys["max_spectral_radius"] >= 1.0:
            return (f"no certificate with rate < 1 on the whole box is possible: the loop {scope}is unstable at a "
                    f"physical point of the box, spectral radius {phys['max_spectral_radius']:.6f} at "
                    f"{phys['at']} (the cover node phi = {ph} has {radii.max():.6f})")
        return (f"no certificate with rate < 1 on the whole box from this cover: the node phi = {ph} of the phi-box "
                f"(the interval hull of the physical box in the lifted ratios) has spectral radius {radii.max():.6f} "
                f">= 1, although the physical corners reach only {phys['max_spectral_radius']:.6f}; that node is "
                f"not a physical plant, so a cover on the physical box itself would be needed")
    last = history[-1] if history else {}
    return (f"no certificate with rate < 1 on the whole box within the node budget: every node is inside the unit "
            f"disk (largest radius {radii.max():.6f}, margin {1 - radii.max():.2e}) but the LMI with the remainder "
            f"(entry bounds up to {cover.components['entry_max']:.3g}) is not feasible on the grid {list(cover.counts)} "
            f"({ms.size} nodes; solver status {last.get('status')!r}, margin t = {last.get('t')}); refining further "
            f"exceeds the node budget")


def controller_record(K) -> dict:
    """The controller matrices and design data stored in the certificate (how to rebuild the loop)."""
    return {
        "Ak": np.asarray(K.Ak).tolist(), "Bk": np.asarray(K.Bk).tolist(),
        "Ck": np.asarray(K.Ck).tolist(), "Dk": np.asarray(K.Dk).tolist(),
        "S": np.asarray(K.S).tolist(), "Phi": np.asarray(K.Phi).tolist(),
        "L": None if K.L is None else np.asarray(K.L).tolist(),
    }
