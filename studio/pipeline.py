"""Orchestration only: problem -> plant -> discretize -> structure -> feed-forward -> design -> verify.

No numerics of its own (architecture.md); every step is a function of the stage modules. The CLI and
the notebooks call :func:`run` (or the steps one by one).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import metrics
from .discretize import DiscretePlant, discretize, readonly
from .errors import ProblemError
from .io.csv import read_csv
from .loop import closed_loop_matrix, marginal_modes
from .lti import lsim
from .plant import BUILDERS, SymbolicPlant, plant_from_matrices
from .problem import Problem
from .signals import MIN_SAMPLES, check_target, iso8608_road
from .simulate import Simulation, simulate
from .smc import CONTROLLER_KINDS, Controller, Surface, build_controller, design_surface, surface_from_S
from .structure import CanonicalForm, canonical_form

__all__ = ["Target", "Design", "Results", "symbolic_plant", "model_plants", "make_target", "make_design", "run",
           "PAPER_VAF"]

#: The paper's VAF table (paper.md), in percent: (body velocity, body acceleration).
PAPER_VAF = {"ff": (73.3, 81.6), "smc": (86.8, 96.1), "smc_de": (99.9, 99.6), "smc_seo": (100.0, 99.7)}


@dataclass(frozen=True)
class Target:
    """Target r (N, p), time t (N,), what it is (``info``, JSON-able), and the drive that made it (if synthetic)."""

    t: np.ndarray
    r: np.ndarray
    info: Mapping[str, Any]
    road: np.ndarray | None = None


@dataclass(frozen=True)
class Design:
    """Canonical form of the nominal model, the sliding surface, Φ and the controllers by kind."""

    canonical: CanonicalForm
    surface: Surface
    Phi: np.ndarray
    controllers: Mapping[str, Controller]


@dataclass(frozen=True)
class Results:
    """Everything one run produced; :mod:`studio.report` turns it into files."""

    problem: Problem
    symbolic: SymbolicPlant
    model: DiscretePlant
    system: DiscretePlant
    target: Target
    drive: Any
    design: Design | None
    simulations: Mapping[str, Simulation]
    metrics: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


def symbolic_plant(problem: Problem) -> SymbolicPlant:
    """The CasADi plant the problem names (builder or expression matrices)."""
    spec = problem.section("plant")
    if "builder" in spec:
        name = spec["builder"]
        if name not in BUILDERS:
            raise ProblemError(f"[plant].builder {name!r} is unknown; available builders: {sorted(BUILDERS)}")
        sp = BUILDERS[name](outputs=problem.outputs)
    else:
        sp = plant_from_matrices(
            name=problem.name,
            param_names=list(problem.params_model),
            A=[list(r) for r in spec["A"]],
            B=[list(r) for r in spec["B"]],
            C=[list(r) for r in spec["C"]],
            state_names=spec.get("states"),
            input_names=spec.get("inputs"),
            output_names=problem.outputs,
        )
    missing = [k for k in sp.param_names if k not in problem.params_model]
    if missing:
        raise ProblemError(f"[parameters.model] is missing {missing}, which plant {sp.name!r} needs")
    unused = [k for k in problem.params_model if k not in sp.param_names]
    if unused and "builder" in spec:
        raise ProblemError(
            f"[parameters.model] has {unused}, which plant {sp.name!r} does not use; its parameters are {list(sp.param_names)}"
        )
    return sp


def model_plants(problem: Problem, sp: SymbolicPlant) -> tuple[DiscretePlant, DiscretePlant]:
    """``(model, system)``: the nominal design model and the true plant, both sampled with exact ZOH.

    With ``[plant] identify = "FILE.csv"`` the design model is identified from that record instead
    (:func:`studio.io.identification.plant_from_problem`); the system still comes from the builder/matrices.
    """
    if "identify" in problem.section("plant"):
        from .io.identification import plant_from_problem

        return plant_from_problem(problem)[0], discretize(sp, problem.params_system, problem.ts)
    return discretize(sp, problem.params_model, problem.ts), discretize(sp, problem.params_system, problem.ts)


def make_target(problem: Problem, system: DiscretePlant, *, target_csv=None) -> Target:
    """The target r: a CSV (``target_csv`` or ``[target] kind = 'file'``) or an ISO 8608 road driven
    through the *system* from rest (``kind = 'iso8608'``)."""
    spec = problem.section("target")
    if target_csv is not None or spec.get("kind") == "file":
        path = target_csv if target_csv is not None else problem.resolve(spec["file"])
        t, r, _ = read_csv(path, problem.outputs, ts=problem.ts, min_rows=MIN_SAMPLES)
        info = {"source": "file", "file": str(path), "samples": int(r.shape[0])}
        return Target(t=readonly(t), r=readonly(r), info=info)
    if not spec:
        raise ProblemError("the problem has no [target] section; add one or pass --target FILE.csv")
    road = iso8608_road(
        road_class=spec["road_class"], speed=float(spec["speed"]), length=float(spec["length"]), ts=problem.ts,
        seed=int(spec["seed"]), taper=float(spec.get("taper", 1.0)),
        n_min=float(spec.get("n_min", 0.011)), n_max=float(spec.get("n_max", 2.83)),
    )
    r, _ = lsim(system.A, system.B, system.C, system.D, road[:, None])
    r = check_target(r, names=problem.outputs)
    t = np.arange(r.shape[0]) * problem.ts
    info = {
        "source": "iso8608", "road_class": spec["road_class"], "speed": float(spec["speed"]),
        "length": float(spec["length"]), "seed": int(spec["seed"]), "taper": float(spec.get("taper", 1.0)),
        "samples": int(r.shape[0]), "driven_through": "system",
        "road_rms": float(np.sqrt(np.mean(road**2))),
    }
    return Target(t=readonly(t), r=readonly(r), info=info, road=readonly(road))


def make_design(problem: Problem, model: DiscretePlant) -> Design | None:
    """Canonical form, surface (disk design or given S), Φ and each requested controller
    (None when ``[controller] kinds = []``: feed-forward only)."""
    ctrl = problem.section("controller")
    kinds = ctrl.get("kinds", CONTROLLER_KINDS)
    if not kinds:
        return None
    tol = problem.section("plant").get("rank_tol")
    cf = canonical_form(model.A, model.B, model.C, tol=tol)
    surf_spec = ctrl["surface"]
    if "S" in surf_spec:
        surface = surface_from_S(cf, [list(r) for r in surf_spec["S"]], model.C, model.B)
    else:
        surface = design_surface(cf, radius=float(surf_spec["radius"]))
    m = model.m
    phi = [float(x) for x in ctrl.get("Phi", [0.0] * m)]
    if len(phi) != m:
        raise ProblemError(f"[controller].Phi has {len(phi)} entries, the plant has m = {m} inputs")
    Phi = np.diag(phi)
    obs = dict(ctrl.get("observer", {}))
    observer = {}
    if "L" in obs:
        observer["L"] = np.array([list(r) for r in obs["L"]], dtype=float)
    elif "radius" in obs:
        observer["radius"] = float(obs["radius"])
    elif "poles" in obs:
        observer["poles"] = obs["poles"] if isinstance(obs["poles"], str) else list(obs["poles"])
    controllers = {}
    leak = float(ctrl.get("estimator_leak", 1.0))
    for kind in kinds:
        extra = observer if kind == "smc_seo" else ({"leak": leak} if kind == "smc_de" else {})
        controllers[kind] = build_controller(kind, cf, surface, Phi, Ts=model.Ts, **extra)
    return Design(canonical=cf, surface=surface, Phi=readonly(Phi), controllers=controllers)


def _feedforward(problem: Problem, model: DiscretePlant, r):
    from .feedforward import feedforward

    spec = dict(problem.section("feedforward"))
    kwargs = {}
    if "weights" in spec:
        w = np.asarray(spec["weights"], dtype=float)
        if w.shape != (model.p,):
            raise ProblemError(f"[feedforward].weights has {w.size} entries, the plant has p = {model.p} outputs")
        kwargs["weights"] = np.diag(w)
    if "limits" in spec:  # drive bounds -> constrained QP (studio.feedforward.normalize_limits)
        kwargs["limits"] = dict(spec["limits"])
    return feedforward(
        model, r, method=spec.get("method", "auto"), reg=float(spec.get("reg", 1e-6)),
        reg_rate=float(spec.get("reg_rate", 0.0)), **kwargs,
    )


def run_metrics(sim: Simulation, r, *, Acl=None) -> dict:
    """Per-run figures: VAF per output, RMS error, RMS/peak drive, closed-loop spectral radius and the
    closed-loop eigenvalues on the unit circle (``unit_circle_modes``, [re, im] pairs)."""
    marg = marginal_modes(Acl) if Acl is not None else np.zeros(0, complex)
    return {
        "unit_circle_modes": [[float(z.real), float(z.imag)] for z in marg],
        "vaf": metrics.vaf(sim.y, r).tolist(),
        "rms_error": metrics.rms_error(sim.y, r).tolist(),
        "rms_drive": float(metrics.rms(sim.u).max()),
        "peak_drive": float(metrics.peak(sim.u).max()),
        "spectral_radius": float(sim.spectral_radius),
    }


def run(problem: Problem, *, target_csv=None) -> Results:
    """The whole pipeline on one problem: design on the model, simulate on the system."""
    sp = symbolic_plant(problem)
    model, system = model_plants(problem, sp)
    design = make_design(problem, model)
    target = make_target(problem, system, target_csv=target_csv)
    drive = _feedforward(problem, model, target.r)
    sims = {"ff": simulate(system, None, drive.u_ff, target.r)}
    controllers = design.controllers if design is not None else {}
    for kind, ctrl in controllers.items():
        sims[kind] = simulate(system, ctrl, drive.u_ff, target.r)
    mets = {
        k: run_metrics(s, target.r, Acl=closed_loop_matrix(system.A, system.B, system.C, controllers.get(k)))
        for k, s in sims.items()
    }
    return Results(problem=problem, symbolic=sp, model=model, system=system, target=target, drive=drive,
                   design=design, simulations=sims, metrics=mets)
