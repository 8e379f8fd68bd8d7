"""Orchestration: the only reader of a :class:`~studio.problem.Problem`.

Every public function here takes a problem (or a file), hands each stage the typed section it needs and
returns frozen values; it has no numerics of its own (architecture.md). The command line, the notebooks
and :mod:`studio.sweep` call these functions; :mod:`studio.report` and :mod:`studio.html` only render the
finished :class:`Results`.

    run(problem)            plant -> (identified) model and system -> design -> target -> drive ->
                            single runs on the system (+ box verification, baseline, comfort, certificate)
    certify(problem)        LMI certificates of the problem's laws over its box (+ design comparison)
    check(path)             re-verify a certificate without any solver, against the problem it names
    identify(record, ...)   a model from a noise-run record (``studio identify``)
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from . import metrics
from .discretize import DiscretePlant, discretize, readonly
from .errors import CertificateError, ProblemError, StudioError
from .io.signals import read_signals
from .loop import closed_loop_matrix, marginal_modes
from .lti import lsim
from .plant import SymbolicPlant, check_physical, contact_points, symbolic_plant
from .problem import Problem, load_problem
from .signals import MIN_SAMPLES, check_target, iso8608_tracks
from .simulate import Simulation, simulate
from .smc import Design, design_laws

__all__ = [
    "Target",
    "Identification",
    "Baseline",
    "Results",
    "plant_of",
    "identification_of",
    "plants_of",
    "target_of",
    "design_of",
    "drive_of",
    "box_of",
    "acceleration_outputs",
    "run",
    "verify_box",
    "baseline_of",
    "comfort_of",
    "certify",
    "check",
    "identify",
    "export",
]

Progress = Callable[[str], None] | None


def _say(progress: Progress, text: str) -> None:
    if progress is not None:
        progress(text)


@dataclass(frozen=True)
class Target:
    """Target r (N, p), time t (N,), what it is (``info``, JSON-able), and the drive that made it (if synthetic)."""

    t: np.ndarray
    r: np.ndarray
    info: Mapping[str, Any]
    road: np.ndarray | None = None


@dataclass(frozen=True)
class Identification:
    """The design model identified from a record: the plant, the subspace model and its validation."""

    plant: DiscretePlant
    model: Any
    validation: Any
    record: Path


@dataclass(frozen=True)
class Baseline:
    """The drive-file iteration on the system (:class:`studio.twr.TWRResult`) and its comparison with
    each controller's single run (``studio.twr.compare_runs``)."""

    result: Any
    comparison: Mapping[str, Any]
    single_run_vaf: Mapping[str, Any]


@dataclass(frozen=True)
class Results:
    """Everything one run produced; :mod:`studio.report` and :mod:`studio.html` turn it into files.

    ``verification`` (box verifier), ``baseline``, ``comfort`` (tracking metrics of each single run) and
    ``certificate`` (the checked summary of a certificate beside the run) are None when not computed.
    """

    problem: Problem
    symbolic: SymbolicPlant
    model: DiscretePlant
    system: DiscretePlant
    target: Target
    drive: Any
    design: Design | None
    simulations: Mapping[str, Simulation]
    metrics: Mapping[str, Mapping[str, Any]]
    identification: Identification | None = None
    verification: Any = None
    baseline: Baseline | None = None
    comfort: Mapping[str, Any] | None = None
    certificate: Mapping[str, Any] | None = None
    timing: Mapping[str, float] | None = None


# ------------------------------------------------------------------------------------------ stages


def plant_of(problem: Problem) -> SymbolicPlant:
    """The CasADi plant of the problem (builder, expression matrices or discrete matrices), its parameter
    values checked for physical sense (:func:`studio.plant.check_physical`) at the model and system points and
    at the corners of the box's range of each parameter."""
    sp = symbolic_plant(problem.plant, problem.parameters, name=problem.name)
    check_physical(sp, problem.params_model, where="[parameters.model]")
    check_physical(sp, problem.params_system, where="[parameters.system]")
    for side, i in (("lo", 0), ("hi", 1)):
        if problem.box:
            pt = dict(problem.params_model) | {k: v[i] for k, v in problem.box.items()}
            check_physical(sp, pt, where=f"[parameters.box] ({side} ends)")
    return sp


def acceleration_outputs(sp: SymbolicPlant) -> list[int]:
    """Indices of the outputs whose declared quantity is a translational acceleration (m/s^2): ISO 2631-1
    W_k applies to those only. A plant that declares no quantities has none."""
    return [i for i, q in enumerate(sp.output_quantities) if q == "acceleration"]


def identification_of(problem: Problem, sp: SymbolicPlant) -> Identification | None:
    """The design model identified from ``[plant] identify`` (None when the problem names no record).

    Columns: ``[plant].inputs`` (default: the plant's input names) and ``[plant].outputs``; the options
    of ``[identification]``.
    """
    from .errors import IdentificationError
    from .identify import to_discrete_plant
    from .io.identification import identify_record

    spec = problem.plant
    if spec.identify is None:
        return None
    opts = problem.identification
    inputs = list(spec.inputs or sp.input_names)
    try:
        model, val = identify_record(
            spec.identify, inputs=inputs, outputs=list(problem.outputs), ts=problem.ts, validation=opts.validate,
            validation_fraction=opts.validation_fraction, order=opts.order, horizon=opts.horizon,
            method=opts.method, feedthrough=opts.feedthrough, gap=opts.gap, remove_means=opts.remove_means,
            blocking_zeros=tuple(opts.blocking_zeros),
        )
    except IdentificationError as exc:
        raise ProblemError(f"[plant].identify = {spec.identify.name!r}: {exc}") from None
    return Identification(plant=to_discrete_plant(model), model=model, validation=val, record=spec.identify)


def plants_of(problem: Problem, sp: SymbolicPlant, identification: Identification | None = None):
    """``(model, system)``: the design model (sampled at the nominal values, or identified) and the true
    plant, both sampled with exact ZOH."""
    system = discretize(sp, problem.params_system, problem.ts)
    if identification is not None:
        return identification.plant, system
    return discretize(sp, problem.params_model, problem.ts), system


def target_of(problem: Problem, system: DiscretePlant, *, target_file=None) -> Target:
    """The target r: a file (``target_file`` or ``[target] kind = 'file'``: CSV or RPC III ``.rsp``/``.tim``,
    channels named as the outputs) or ISO 8608 roads driven through the *system* from rest
    (``kind = 'iso8608'``, one track per drive)."""
    spec = problem.target
    if target_file is not None or (spec is not None and spec.kind == "file"):
        path = Path(target_file) if target_file is not None else spec.file
        t, r, _ = read_signals(path, problem.outputs, ts=problem.ts, min_rows=MIN_SAMPLES)
        r = check_target(r, names=problem.outputs, where=path.name)
        info = {"source": "file", "file": str(path), "samples": int(r.shape[0])}
        return Target(t=readonly(t), r=readonly(r), info=MappingProxyType(info))
    if spec is None:
        raise ProblemError("the problem has no [target] section; add one or pass --target FILE.csv")
    m = system.m
    if spec.positions is not None:
        positions = spec.positions
        if len(positions) != m:
            raise ProblemError(f"[target].positions has {len(positions)} points, the plant has m = {m} drives")
    else:
        positions = contact_points(problem.plant.builder, m, problem.params_system, wheelbase=spec.wheelbase,
                                   track=spec.track)
    road = iso8608_tracks(road_class=spec.road_class, speed=spec.speed, length=spec.length, ts=problem.ts,
                          seed=spec.seed, taper=spec.taper, n_min=spec.n_min, n_max=spec.n_max, positions=positions)
    r, _ = lsim(system.A, system.B, system.C, system.D, road)
    r = check_target(r, names=problem.outputs)
    t = np.arange(r.shape[0]) * problem.ts
    info = {
        "source": "iso8608", "road_class": spec.road_class, "speed": spec.speed, "length": spec.length,
        "seed": spec.seed, "taper": spec.taper, "samples": int(r.shape[0]), "driven_through": "system",
        "road_rms": np.sqrt(np.mean(road**2, axis=0)).tolist(), "positions": [list(p) for p in positions],
    }
    return Target(t=readonly(t), r=readonly(r), info=MappingProxyType(info), road=readonly(road))


def design_of(problem: Problem, model: DiscretePlant) -> Design | None:
    """Canonical form, surface, Φ and each requested law (None for a feed-forward-only problem)."""
    return design_laws(model, problem.controller, rank_tol=problem.plant.rank_tol)


#: surface radii the certified design scans (the speed of the sliding motion is a bandwidth too), reaching-law
#: poles and observer radii: a coarse grid of studio.noise's (the rig problems' choices fall on it)
CERTIFIED_SURFACE_RADII = (0.5, 0.7, 0.85)
CERTIFIED_PHIS = (0.0, 0.3, 0.6, 0.85)
CERTIFIED_OBSERVER_RADII = (0.8, 0.95)
#: LMI proposals per law taken to the verifier (best screened first)
CERTIFIED_LMI_PROPOSALS = 4
#: VAF every output should reach in the worst case over the box (the rig goal)
WORST_CASE_GOAL = 99.5
#: how much nominal tracking (points of VAF) the certified design may give up against the design as given
NOMINAL_SLACK = 0.05


def uses_certified_design(problem: Problem) -> bool:
    """Whether the laws are the certified design (``[controller] design``; 'auto': a box and nothing set)."""
    spec = problem.controller
    if not spec.kinds or spec.design == "given":
        return False
    if spec.design == "certified":
        return True
    return bool(problem.box) and not spec.explicit


def certified_design(problem: Problem, sp: SymbolicPlant, model: DiscretePlant, system: DiscretePlant, target,
                     drive, *, progress: Progress = None) -> Design:
    """Per law the certified design with the best worst-case tracking over the box (issue: robust on a rig).

    Candidates per law: the designed bandwidth (:func:`studio.noise.design_bandwidth`: Φ, the leak, the
    observer radius chosen from the ``[verify]`` noise, the limits and the target, on surfaces of radii
    :data:`CERTIFIED_SURFACE_RADII`) with its shortlist, and the best-screened LMI proposals of
    :func:`studio.lmi.synthesis.candidate_designs`; every one fed the applied drive (anti-windup) as the
    problem asks. Each candidate's worst case over the box is simulated with the rig effects
    (:func:`studio.verify.worst_case_evaluator`) and :func:`studio.verify.pick_design` takes the best that is
    certified over the box (:func:`studio.lmi.certify.certify_controller`: a decay rate < 1 for the full loop,
    or relative to the proven z = 1 line) and keeps the nominal tracking of the design as given within
    :data:`NOMINAL_SLACK` points. A law for which no candidate is certified still runs: the best uncertified
    candidate, marked so.
    """
    import dataclasses

    from .lmi.certify import certify_controller
    from .lmi.synthesis import candidate_designs
    from .noise import bandwidth_candidates, design_bandwidth
    from .smc import design_surface, with_anti_windup
    from .verify import pick_design, worst_case_evaluator

    spec = problem.controller
    given = design_laws(model, dataclasses.replace(spec, design="given"), rank_tol=problem.plant.rank_tol)
    cf = given.canonical
    box = box_of(problem, sp)
    ts = problem.ts
    u_ff, r = np.asarray(drive.u_ff), np.asarray(target.r)
    from .box import box_points

    pts = [problem.params_model, problem.params_system] + box_points(problem.box, problem.params_model,
                                                                      kind="vertices")
    plants = [discretize(sp, pt, ts) for pt in pts]
    ver = problem.verify
    # candidates are compared at the model, the system and the corners of the box (the run's verification then
    # covers all the points of [verify])
    evaluate = worst_case_evaluator(sp, u_ff, r, ts=ts, box=problem.box, model_params=problem.params_model,
                                    system_params=problem.params_system,
                                    settings=dataclasses.replace(ver, points=("vertices",)),
                                    wk_channels=acceleration_outputs(sp))
    surfaces = []
    for rad in CERTIFIED_SURFACE_RADII:
        try:
            surfaces.append(design_surface(cf, radius=rad))
        except StudioError:
            continue
    if not surfaces:
        surfaces = [given.surface]

    def nominal(K):
        return metrics.vaf(simulate(system, K, u_ff, r).y, r)

    cache: dict = {}

    def certified(name, K):
        key = (K.kind, K.Ak.tobytes(), K.Bk.tobytes(), K.Ck.tobytes(), K.Dk.tobytes())
        if key not in cache:
            _say(progress, f"certifying the candidate {name}")
            # whether it is certified, not its best rate: the first proof at rate 1 settles it (rate_tol = 1 stops
            # the rate search there; the run's certificate searches the rate of the law chosen)
            e = certify_controller(sp, ts, box, K, find_gamma=False, rate_tol=1.0)
            cache[key] = e.get("rate") is not None or e.get("complement_rate") is not None
        return cache[key]

    controllers, choices = {}, {}
    for kind in spec.kinds:
        _say(progress, f"certified design of {kind}: candidates")
        aw = (with_anti_windup if spec.anti_windup else (lambda K: K))
        ctrls, labels = bandwidth_candidates(kind, cf, surfaces, Ts=ts, phis=CERTIFIED_PHIS, leaks=(1.0,),
                                             observer_radii=CERTIFIED_OBSERVER_RADII, anti_windup=spec.anti_windup)
        bd = design_bandwidth(ctrls, plants, u_ff, r, noise_std=ver.noise, band=ver.band, u_min=ver.u_min,
                              u_max=ver.u_max, rate_max=ver.rate_max, labels=labels)
        cands = {"as given": given.controllers[kind], "bandwidth design": bd.controller}
        for i in bd.shortlist(3):
            cands.setdefault(f"bandwidth #{i}", bd.candidates[i])
        try:
            props = candidate_designs(sp, ts, box, kind, nominal=model)["candidates"][:CERTIFIED_LMI_PROPOSALS]
        except StudioError:
            props = []
        for i, c in enumerate(props):
            cands[f"LMI proposal #{i}"] = aw(c["controller"])
        _say(progress, f"certified design of {kind}: worst case of {len(cands)} candidates over the box")
        worst = evaluate(cands)
        floor = nominal(given.controllers[kind]) - NOMINAL_SLACK
        choice = pick_design(cands, lambda names, worst=worst: {n: worst[n] for n in names}, certified=certified,
                             nominal=nominal, nominal_floor=floor, goal=WORST_CASE_GOAL)
        if choice.controller is None:  # nothing certified: the best worst case, uncertified
            best = choice.table[0]["name"] if choice.table else "as given"
            controllers[kind] = cands[best]
            choices[kind] = {"name": best, "certified": False, "rule": choice.rule + "; no candidate is certified "
                             "over the box: the best worst case runs, uncertified", "table": choice.table}
        else:
            controllers[kind] = choice.controller
            choices[kind] = {"name": choice.name, "certified": True, "rule": choice.rule, "table": choice.table}
    controllers = {k: K.named(model.output_names, model.input_names) for k, K in controllers.items()}
    return dataclasses.replace(given, controllers=MappingProxyType(controllers), choices=MappingProxyType(choices))


def drive_of(problem: Problem, model: DiscretePlant, r):
    """The feed-forward drive for the target ``r`` on the design model (``[feedforward]``)."""
    from .feedforward import feedforward

    spec = problem.feedforward
    kwargs = {}
    if spec.weights is not None:
        w = np.asarray(spec.weights, dtype=float)
        if w.shape != (model.p,):
            raise ProblemError(f"[feedforward].weights has {w.size} entries, the plant has p = {model.p} outputs")
        kwargs["weights"] = np.diag(w)
    if spec.limits is not None:
        lim = spec.limits.as_mapping()
        lim["qp_solver"] = spec.qp.qp_solver
        for k in ("window", "preview"):
            if getattr(spec.qp, k) is not None:
                lim[k] = getattr(spec.qp, k)
        kwargs["limits"] = lim
    return feedforward(model, r, method=spec.method, reg=spec.reg, reg_rate=spec.reg_rate, **kwargs)


def box_of(problem: Problem, sp: SymbolicPlant):
    """The problem's parameter box (``[parameters.box]``) as a :class:`Box`; other parameters fixed at
    their model values."""
    from .box import Box

    names = tuple(k for k in sp.param_names if k in problem.box)
    fixed = {k: float(problem.params_model[k]) for k in sp.param_names if k not in problem.box}
    return Box(names, [problem.box[k][0] for k in names], [problem.box[k][1] for k in names],
               [problem.params_model[k] for k in names], fixed)


def single_run_metrics(sim: Simulation, r, *, Acl=None) -> dict:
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


def verify_box(problem: Problem, res: Results):
    """The verifier over the parameter box (``[verify]``: points, rig effects) for one run's design,
    target and drive: :class:`studio.verify.BoxVerification`."""
    from .verify import verify_over_box

    controllers = {"ff": None}
    if res.design is not None:
        controllers.update(res.design.controllers)
    return verify_over_box(res.symbolic, controllers, res.drive.u_ff, res.target.r, ts=problem.ts,
                           box=problem.box, model_params=problem.params_model,
                           system_params=problem.params_system, settings=problem.verify,
                           wk_channels=acceleration_outputs(res.symbolic))


def baseline_of(problem: Problem, res: Results, *, controller_vaf: Mapping) -> Baseline:
    """The drive-file iteration on the *system* for the run's target (``[baseline]``), with the rig effects
    of ``[verify]`` (noise, actuator limits, nonlinear terms) as the controllers' verification has them,
    compared with each controller's single run (``controller_vaf``: kind -> VAF per output)."""
    from dataclasses import replace

    from .rig import rig_from_settings
    from .twr import compare_runs, rig_runner, twr_baseline

    u_ff = np.asarray(res.drive.u_ff)
    settings = problem.baseline
    if settings.ident_rms is None:
        rms = float(np.sqrt(np.mean(u_ff**2)))
        if rms > 0:
            settings = replace(settings, ident_rms=rms)
    verify = problem.verify
    rig = rig_from_settings(verify, res.symbolic)
    run_ = rig_runner(res.symbolic, problem.params_system, ts=problem.ts, rig=rig) if rig.active else None
    peak_max = None
    if verify.u_min is not None or verify.u_max is not None:
        lo = np.full(res.system.m, np.inf) if verify.u_min is None else -np.asarray(verify.u_min)
        hi = np.full(res.system.m, np.inf) if verify.u_max is None else np.asarray(verify.u_max)
        peak_max = np.minimum(lo, hi)
    result = twr_baseline(res.system, np.asarray(res.target.r), settings=settings, run=run_, peak_max=peak_max,
                          rate_max=verify.rate_max)
    vafs = {k: [float(x) for x in v] for k, v in controller_vaf.items()}
    return Baseline(result=result, comparison=MappingProxyType(compare_runs(result, vafs)),
                    single_run_vaf=MappingProxyType(vafs))


def comfort_of(problem: Problem, res: Results, *, band=None) -> dict:
    """:class:`studio.comfort.TrackingMetrics` of each single run on the system (kind -> metrics)."""
    from .comfort import tracking_metrics

    wk = acceleration_outputs(res.symbolic)
    r = np.asarray(res.target.r)
    return {k: tracking_metrics(np.asarray(s.y), r, np.asarray(s.u), problem.ts, band=band, wk_channels=wk)
            for k, s in res.simulations.items()}


def run(problem: Problem, *, target_file=None, verify: bool = False, baseline: bool = False,
        certificate=None, progress: Progress = None) -> Results:
    """The whole pipeline on one problem: design on the model, simulate on the system.

    Parameters
    ----------
    target_file : path, optional
        A measured target replacing the problem's ``[target]``.
    verify : bool
        Also run the verifier over the box (``[verify]``) and the comfort metrics of each single run.
    baseline : bool
        Also run the drive-file iteration baseline (needs ``verify``: it is compared with the controllers'
        single runs under the same rig effects).
    certificate : path, optional
        A certificate (``certificate.json``) to check against this problem and summarise in the results;
        one that does not check is reported as such, never embedded as valid.
    progress : callable, optional
        Receives a short status line before each long step.
    """
    import dataclasses

    t0 = time.perf_counter()
    timing = {}
    sp = plant_of(problem)
    ident = None
    if problem.plant.identify is not None:
        _say(progress, "identifying the design model from the record")
        ident = identification_of(problem, sp)
    model, system = plants_of(problem, sp, ident)
    if problem.controller.kinds:  # what the method needs of the plant, before the target and the drive
        from .smc import check_minimum_phase
        from .structure import canonical_form

        check_minimum_phase(canonical_form(model.A, model.B, model.C, tol=problem.plant.rank_tol))
    target = target_of(problem, system, target_file=target_file)
    _say(progress, "feed-forward drive")
    drive = drive_of(problem, model, target.r)
    if uses_certified_design(problem):
        design = certified_design(problem, sp, model, system, target, drive, progress=progress)
    else:
        _say(progress, "designing the sliding-mode laws")
        design = design_of(problem, model)
    sims = {"ff": simulate(system, None, drive.u_ff, target.r)}
    controllers = design.controllers if design is not None else {}
    for kind, ctrl in controllers.items():
        sims[kind] = simulate(system, ctrl, drive.u_ff, target.r)
    mets = {
        k: single_run_metrics(s, target.r, Acl=closed_loop_matrix(system.A, system.B, system.C, controllers.get(k)))
        for k, s in sims.items()
    }
    timing["design_and_runs"] = time.perf_counter() - t0
    res = Results(problem=problem, symbolic=sp, model=model, system=system, target=target, drive=drive,
                  design=design, simulations=MappingProxyType(sims), metrics=MappingProxyType(mets),
                  identification=ident)
    extra: dict = {}
    if verify or baseline:
        t1 = time.perf_counter()
        _say(progress, "verifying over the parameter box")
        ver = verify_box(problem, res)
        extra["verification"] = ver
        extra["comfort"] = MappingProxyType(comfort_of(problem, res, band=ver.settings.band))
        timing["verification"] = time.perf_counter() - t1
        if baseline:
            t1 = time.perf_counter()
            _say(progress, "drive-file iteration baseline")
            single = {k: ver.metrics[k].vaf[ver.labels.index("system")] for k in ver.metrics}
            extra["baseline"] = baseline_of(problem, res, controller_vaf=single)
            timing["baseline"] = time.perf_counter() - t1
    if certificate is not None:
        extra["certificate"] = certificate_summary(problem, sp, certificate)
    timing["total"] = time.perf_counter() - t0
    return dataclasses.replace(res, timing=MappingProxyType(timing), **extra)


# ------------------------------------------------------------------------------------------ certificates


def certify(problem: Problem, *, kinds=None, method: str = "pdlf", counts=None, gamma_max: float = 2.0,
            find_gamma: bool = True, design: Design | None = None, synthesize: bool = False,
            max_nodes: int | None = None, workers: int | None = None, progress: Progress = None) -> dict:
    """The certificate (dict) of every controller of a problem over its box; see :mod:`studio.certificate`.

    The laws are certified in parallel processes where cores are idle (``workers``,
    :func:`studio.lmi.certify.certify_controllers`). With ``synthesize``, each controller entry also carries
    ``designs``: the paper's hand-picked design, the problem file's pole-placement design and the
    LMI-synthesised one (:func:`studio.lmi.synthesis.add_designs`), each certified over the same box
    (``strict``, ``rate``, ``gamma``, proofs, S, Φ, L). The laws certified are those of the problem's design as
    ``studio run`` makes it (the certified design where the problem asks for it).
    """
    from .certificate import issue
    from .lmi._solve import solver_versions
    from .lmi.certify import DEFAULT_MAX_NODES, certify_controllers, controller_record

    t0 = time.perf_counter()
    if not problem.controller.kinds and design is None:
        raise ProblemError(f"{problem.name} designs no feedback law ([controller] kinds = []): there is nothing to "
                           f"certify; `studio run` verifies its feed-forward drive")
    sp = plant_of(problem)
    ident = identification_of(problem, sp) if problem.plant.identify is not None else None
    model, system = plants_of(problem, sp, ident)
    if design is None:
        if uses_certified_design(problem):
            target = target_of(problem, system)
            design = certified_design(problem, sp, model, system, target, drive_of(problem, model, target.r),
                                      progress=progress)
        else:
            design = design_of(problem, model)
    box = box_of(problem, sp)
    controllers: Mapping = design.controllers
    kinds = list(kinds) if kinds else list(controllers)
    unknown = [k for k in kinds if k not in controllers]
    if unknown:
        raise ProblemError(f"the problem designs {list(controllers)}; cannot certify {unknown}")
    out = {
        "problem": problem.name,
        "problem_file": str(problem.path) if problem.path else None,
        "problem_hash": problem.file_hash,
        "ts": problem.ts,
        "box": box.to_dict(),
        "versions": solver_versions(),
        "controllers": {},
    }
    opts = dict(method=method, counts=counts, gamma_max=gamma_max, find_gamma=find_gamma,
                max_nodes=DEFAULT_MAX_NODES if max_nodes is None else max_nodes)
    jobs: dict = {}
    after: dict = {}
    if synthesize:  # the compared designs are certified in the same pool as the laws (one balanced run)
        from .lmi.synthesis import design_jobs, racing

        _say(progress, "synthesising the designs to compare")
        jobs, metas = design_jobs(plant=sp, Ts=problem.ts, nominal_params=problem.params_model, model=model,
                                  design=design, box=box, kinds=kinds, progress=progress)
        after = racing(jobs)
    entries = certify_controllers(sp, problem.ts, box, {**{kind: controllers[kind] for kind in kinds}, **jobs},
                                  workers=workers, progress=progress, after=after, **opts)
    for kind in kinds:
        entry = entries[kind]
        entry["controller"] = controller_record(controllers[kind])
        how = "the certified design of studio run" if design.choices is not None else \
            "the problem file's [controller] section"
        entry["design"] = {"name": "pole_placement" if design.choices is None else "certified", "source": how}
        out["controllers"][kind] = entry
    out["timing"] = {"total": time.perf_counter() - t0}
    cert = issue(out)
    if synthesize:
        from .lmi.synthesis import add_designs

        cert = add_designs(cert, plant=sp, Ts=problem.ts, nominal_params=problem.params_model, model=model,
                           design=design, box=box, kinds=kinds, method=method, counts=counts, gamma_max=gamma_max,
                           find_gamma=find_gamma, max_nodes=opts["max_nodes"], workers=workers, progress=progress,
                           prepared=(jobs, metas, {name: entries[name] for name in jobs}))
    return cert


def _problem_data(problem: Problem, sp: SymbolicPlant | None = None):
    """What :func:`studio.certificate.check` compares a certificate with: the problem's name, file and hash,
    sampling time, box, plant and the controllers it designs now (no solver: the design is pole placement)."""
    from .certificate import ProblemData

    sp = sp if sp is not None else plant_of(problem)
    ident = identification_of(problem, sp) if problem.plant.identify is not None else None
    model, _ = plants_of(problem, sp, ident)
    design = design_of(problem, model)
    rebuild = None
    if design is not None and uses_certified_design(problem):
        from .smc import build_controller, surface_from_S

        cf = design.canonical

        def rebuild(kind, S, Phi, L, Ak):
            """The law ``kind`` on the problem's model from stored design data (no solver)."""
            opts = {}
            if kind == "smc_de":
                opts["leak"] = float(np.asarray(Ak)[0, 0])  # Ak = [[λI, -Φ], [0, 0]] (smc.estimator_controller)
            elif kind == "smc_seo":
                if L is None:
                    raise ProblemError("the observer law's certificate stores no observer gain L")
                opts["L"] = np.asarray(L)
            surface = surface_from_S(cf, np.asarray(S), model.C, model.B)
            return build_controller(kind, cf, surface, np.asarray(Phi), Ts=problem.ts, **opts)
    return ProblemData(name=problem.name, file=str(problem.path) if problem.path is not None else None,
                       file_hash=problem.file_hash, ts=float(problem.ts), box=box_of(problem, sp).to_dict(),
                       plant=sp, controllers=MappingProxyType(dict(design.controllers) if design is not None else {}),
                       rebuild=rebuild)


def _named_problem_file(cert: Mapping, certificate) -> tuple[Path | None, str | None]:
    """The problem file a certificate names (as written, else relative to the certificate's folder), or why not."""
    pf = cert.get("problem_file")
    if not isinstance(pf, str) or not pf:
        return None, ("the certificate names no problem file, so the plant cannot be re-derived; check the stored "
                      "data only with --no-rebuild")
    path = Path(pf)
    if not path.is_file() and not path.is_absolute() and not isinstance(certificate, Mapping):
        alt = Path(certificate).parent / path
        if alt.is_file():
            path = alt
    if not path.is_file():
        return None, (f"the problem file {pf} named by the certificate does not exist (or is not a file), so the "
                      f"plant cannot be re-derived and the claims cannot be checked against the problem; restore it, "
                      f"or check the stored data only with --no-rebuild")
    return path, None


def check(certificate, *, rebuild: bool | None = None, problem: Problem | None = None):
    """Re-verify a certificate without any solver, against the problem it names (:func:`studio.certificate.check`).

    Parameters
    ----------
    certificate : path, dict or Certificate
    rebuild : bool or None
        None or True (default): the problem file the certificate names must exist and have the hash the
        certificate states; the plant lift, the closed loop, the box and the controllers are re-derived
        from it. A missing, unreadable or changed problem file makes the check fail (``valid`` False, with
        the reason). False (``studio check --no-rebuild``): only the stored data are checked, and the
        verdict says so.
    problem : Problem, optional
        Check against this problem (e.g. the run's) instead of loading the file the certificate names.

    Returns
    -------
    studio.certificate.CheckResult

    Raises
    ------
    CertificateError
        The certificate itself is unreadable or malformed (exit 2).
    """
    import os

    from .certificate import Certificate, load
    from .certificate import check as check_certificate
    from .errors import OptionError

    if isinstance(certificate, Certificate):
        cert = dict(certificate.data)
    elif isinstance(certificate, Mapping):
        cert = dict(certificate)
    elif isinstance(certificate, str | os.PathLike):
        cert = load(certificate)
    else:
        raise CertificateError(f"check() takes a certificate file, dict or Certificate, not "
                               f"{type(certificate).__name__}")
    if rebuild is False:
        if problem is not None:
            raise OptionError("check(..., rebuild=False) checks the stored data only; do not also pass problem=")
        return check_certificate(cert)
    if problem is None:
        path, why = _named_problem_file(cert, certificate)
        if why is not None:
            return check_certificate(cert, problem_unavailable=why)
        try:
            problem = load_problem(path)
        except StudioError as exc:
            return check_certificate(cert, problem_unavailable=f"the problem file {path} named by the certificate "
                                                               f"cannot be used: {exc}")
    try:
        data = _problem_data(problem)
    except StudioError as exc:
        return check_certificate(cert, problem_unavailable=f"the problem {problem.name!r} cannot be rebuilt for the "
                                                           f"check: {exc}")
    return check_certificate(cert, problem=data)


def certificate_summary(problem: Problem, sp: SymbolicPlant, path) -> dict:
    """What a report shows of a certificate beside a run: only one that checks against *this* problem.

    The certificate is re-checked against the run's problem (not the file it names); a forged one (a claim
    not re-derived), a foreign one (issued for another problem file) or a stale one (the problem file changed
    since) is refused, with the reason (``valid`` False, ``reason``). Valid: the format, digest, verdict and
    per controller the headline numbers and the sentence of what is proven (``statement``).
    """
    from .certificate import load

    path = Path(path)
    out: dict = {"file": str(path)}
    try:
        cert = load(path)
        res = check(cert, problem=problem)
    except (StudioError, OSError) as exc:  # unreadable or malformed: not embedded, with the reason
        return out | {"valid": False, "reason": str(exc)}
    out["verdict"] = res.verdict
    out["valid"] = bool(res.valid)
    if not res.valid:
        out["reason"] = "; ".join(str(f) for f in res.failures[:3]) + (
            f" (and {len(res.failures) - 3} more)" if len(res.failures) > 3 else "")
        return out
    statements = {law.label: law.statement for law in res.laws}
    out["format"] = cert.get("format")
    out["digest"] = cert.get("digest")
    out["controllers"] = {
        k: {key: c.get(key) for key in ("method", "strict", "rate", "complement_rate", "gamma", "unit_circle_mode",
                                         "why_no_rate")} | {"statement": statements.get(k)}
        for k, c in dict(cert.get("controllers", {})).items()
    }
    return out


# ------------------------------------------------------------------------------------------ identification


def identify(record, *, inputs, outputs, ts=None, validation=None, order=None, horizon=None, method="moesp",
             feedthrough="auto", blocking_zeros=()):
    """``(IdentifiedModel, Validation)`` from a noise-run record (``studio identify``)."""
    from .io.identification import identify_record

    return identify_record(record, inputs=inputs, outputs=outputs, ts=ts, validation=validation, order=order,
                           horizon=horizon, method=method, feedthrough=feedthrough,
                           blocking_zeros=tuple(blocking_zeros))


# ------------------------------------------------------------------------------------------ export


def export(problem: Problem, folder, *, kinds=None, progress: Progress = None) -> dict:
    """Write each law of the problem's design for a rig's real-time target: ``folder/<kind>/`` with
    ``controller.json`` (discrete state space, names, Ts, S, Φ, L) and C sources generated by CasADi of
    one step, plus ``replay.c`` (:func:`studio.export.export_controller`). Returns ``{kind:
    ControllerExport}``."""
    from .export import export_controller

    sp = plant_of(problem)
    ident = identification_of(problem, sp) if problem.plant.identify is not None else None
    model, _ = plants_of(problem, sp, ident)
    _say(progress, "designing the sliding-mode laws")
    design = design_of(problem, model)
    if design is None:
        raise ProblemError(f"{problem.name} designs no feedback law ([controller] kinds = []): there is no "
                           f"controller to export; its drive file is written by `studio run`")
    kinds = list(kinds) if kinds else list(design.controllers)
    unknown = [k for k in kinds if k not in design.controllers]
    if unknown:
        raise ProblemError(f"the problem designs {list(design.controllers)}; cannot export {unknown}")
    out = {}
    for kind in kinds:
        _say(progress, f"exporting {kind}")
        out[kind] = export_controller(design.controllers[kind], folder, output_names=list(model.output_names),
                                      input_names=list(model.input_names))
    return out
