"""Certify the paper's controllers over a problem's parameter box (stage *certify*, solver side).

For each controller: the sound cover of :mod:`studio.lmi.cover` (affine lift, grid, remainder radius,
exact deflation of a proven unit-circle mode), the PDLF (or QS) LMIs of :mod:`studio.lmi.analysis`, the
best certified rate ρ* by bisection and the parameter margin γ* (largest scaling of the box about the
nominal point whose whole continuum is certified stable). Everything needed to re-check the result
without a solver goes into the certificate (:mod:`studio.certificate`).
"""

from __future__ import annotations

import time
from typing import Mapping

import numpy as np

from ..errors import InfeasibleError, StudioError
from ..loop import closed_loop_matrix
from ._solve import solver_versions
from .analysis import best_rate, lyapunov_lmi, parameter_margin
from .cover import ARGUMENT, Box, IntervalUnsupported, affine_lift, cover_box

__all__ = ["box_of_problem", "certify_controller", "certify_problem", "proof_record"]


def box_of_problem(problem, plant) -> Box:
    """The problem's parameter box (``[parameters.box]``), other parameters fixed at their model values."""
    names = tuple(k for k in plant.param_names if k in problem.box)
    fixed = {k: float(problem.params_model[k]) for k in plant.param_names if k not in problem.box}
    return Box(
        names,
        [problem.box[k][0] for k in names],
        [problem.box[k][1] for k in names],
        [problem.params_model[k] for k in names],
        fixed,
    )


def proof_record(cover, res, *, gamma: float, claim: str) -> dict:
    """One checkable proof: the set, the matrices, the Lyapunov data, the solver evidence."""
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
        "delta": cover.delta.tolist(),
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
        "solver": {**res.record.to_dict(), "t": res.t, "min_slack": float(np.min(res.slack))},
        "argument": ARGUMENT,
    }


def _mode_text(cover) -> str:
    return (
        "closed-loop eigenvalue z = 1 on the whole box: " + cover.deflation_proof + ". No strict margin exists "
        "for the full state; the certified rate applies to the motion relative to the offset line span(v) "
        "(exact quotient by the invariant subspace: Ã = V⊥ᵀ A_cl V⊥). Remedy: measure a displacement "
        "(e.g. suspension deflection or body displacement) so that z = 1 is no longer an invariant zero, or "
        "drop the integrating disturbance estimator / leak it (d[k] = λ d[k-1] + ..., λ < 1)"
    )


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
) -> dict:
    """Certify one controller; returns the certificate entry (JSON-able dict) of :mod:`studio.certificate`.

    Keys: ``strict`` (spectral radius < 1 proven for the whole box, for the full state), ``rate`` (the
    certified ρ* over the box, or None), ``complement_rate`` (ρ* of the deflated loop if a unit-circle
    mode was removed), ``gamma`` (γ*, or None), ``argument``, ``unit_circle_mode``, ``proofs`` (checkable
    records), ``nodes`` (spectral radii at the cover's nodes), ``timing``.
    """
    t0 = time.perf_counter()
    out: dict = {"kind": controller.kind, "method": method, "argument": ARGUMENT}
    try:
        lift = affine_lift(plant, box, Ts)
        cover = cover_box(plant, Ts, box, controller, closed_loop=closed_loop_matrix, counts=counts, lift=lift)
    except IntervalUnsupported as exc:
        out.update(strict=False, rate=None, complement_rate=None, gamma=None, proofs=[],
                   argument=f"no sound cover of the box could be built: {exc}")
        return out
    deflated = cover.deflated.shape[1] > 0
    ms = cover.matrix_set()
    radii = ms.spectral_radii()
    out["nodes"] = {
        "count": int(ms.size),
        "max_spectral_radius": float(radii.max()),
        "max_full_spectral_radius": float(max(abs(np.linalg.eigvals(A)).max() for A in cover.full_matrices)),
        "delta_max": float(cover.delta.max()),
    }
    out["unit_circle_mode"] = _mode_text(cover) if deflated else None
    proofs = []
    rr = best_rate(ms, method=method, tol=rate_tol, rate_max=1.0)
    out["rate_search"] = {"n_solves": rr.n_solves, "statuses": list(rr.statuses), "lower": rr.lower,
                          "compile_time": rr.compile_time, "solve_time": rr.solve_time, "total_time": rr.total_time}
    rate = rr.rate
    if rate is not None:
        scope = "the motion relative to the invariant z = 1 line" if deflated else "the full closed-loop state"
        proofs.append(proof_record(cover, rr.result, gamma=1.0,
                                   claim=f"every eigenvalue of {scope} has modulus < rate, for every point of the box"))
    gamma = None
    if find_gamma:
        scaling = None

        def set_of_gamma(g):
            try:
                lg = affine_lift(plant, box.scaled(g), Ts)
                cg = cover_box(plant, Ts, box.scaled(g), controller, closed_loop=closed_loop_matrix,
                               counts=counts, lift=lg, scaling=scaling)
            except (IntervalUnsupported, StudioError) as exc:
                raise InfeasibleError(str(exc)) from None
            if cg.deflated.shape[1] != cover.deflated.shape[1]:
                raise InfeasibleError("the unit-circle structure changed with the box size")
            set_of_gamma.covers[g] = cg
            return cg.matrix_set()

        set_of_gamma.covers = {}
        scaling = (cover.scaling[: lift.n], cover.scaling[lift.n :])
        if rate is not None:
            # γ = 1 is certified at rate < 1: search above it only
            mr = parameter_margin(lambda g: set_of_gamma(1.0 + g), rate=1.0, method=method,
                                  gamma_max=max(gamma_max - 1.0, 1e-6), tol=gamma_tol)
            gamma = 1.0 + (mr.gamma or 0.0)
            if mr.gamma:
                proofs.append(proof_record(set_of_gamma.covers[1.0 + mr.gamma], mr.result, gamma=gamma,
                                           claim="stability (modulus < rate = 1) on the box scaled by gamma"))
        else:
            mr = parameter_margin(set_of_gamma, rate=1.0, method=method, gamma_max=1.0, tol=gamma_tol)
            if mr.gamma:
                gamma = mr.gamma
                proofs.append(proof_record(set_of_gamma.covers[mr.gamma], mr.result, gamma=gamma,
                                           claim="stability (modulus < rate = 1) on the box scaled by gamma"))
        out["gamma_search"] = {"n_solves": mr.n_solves, "capped": mr.capped, "upper": mr.upper,
                               "total_time": mr.total_time}
    out["strict"] = bool(rate is not None and not deflated)
    out["rate"] = float(rate) if (rate is not None and not deflated) else None
    out["complement_rate"] = float(rate) if (rate is not None and deflated) else None
    out["gamma"] = gamma
    out["proofs"] = proofs
    if rate is None:
        out["why_no_rate"] = (
            f"no certificate with rate < 1 on the whole box: max spectral radius at the cover nodes "
            f"{radii.max():.6f} (the nodes span the phi-box hull, a superset of the physical box), "
            f"remainder radius up to {cover.delta.max():.3g}, LMI statuses {list(rr.statuses)}"
        )
    out["timing"] = {"total": time.perf_counter() - t0}
    return out


def certify_problem(problem, *, kinds=None, method: str = "pdlf", counts=None, gamma_max: float = 2.0,
                    find_gamma: bool = True, design=None) -> dict:
    """The certificate (dict) of every controller of a problem; see :mod:`studio.certificate`."""
    from ..pipeline import make_design, model_plants, symbolic_plant

    sp = symbolic_plant(problem)
    model, _ = model_plants(problem, sp)
    design = design if design is not None else make_design(problem, model)
    box = box_of_problem(problem, sp)
    controllers: Mapping = design.controllers if design is not None else {}
    kinds = list(kinds) if kinds else list(controllers)
    out = {
        "problem": problem.name,
        "problem_file": str(problem.path) if problem.path else None,
        "problem_hash": problem.file_hash,
        "ts": problem.ts,
        "box": box.to_dict(),
        "versions": solver_versions(),
        "controllers": {},
    }
    if design is None:
        out["note"] = "feed-forward only ([controller] kinds = []): no feedback loop to certify"
    for kind in kinds:
        K = controllers[kind]
        entry = certify_controller(sp, problem.ts, box, K, method=method, counts=counts, gamma_max=gamma_max,
                                   find_gamma=find_gamma)
        entry["controller"] = {
            "Ak": np.asarray(K.Ak).tolist(), "Bk": np.asarray(K.Bk).tolist(),
            "Ck": np.asarray(K.Ck).tolist(), "Dk": np.asarray(K.Dk).tolist(),
            "S": np.asarray(K.S).tolist(), "Phi": np.asarray(K.Phi).tolist(),
            "L": None if K.L is None else np.asarray(K.L).tolist(),
        }
        out["controllers"][kind] = entry
    from ..certificate import issue

    return issue(out)
