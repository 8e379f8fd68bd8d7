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
    assess(problem, file)   the acceptance criteria of a measured response (``studio assess``)
    iterate(problem, ...)   the next feed-forward from the measured response of a run (``studio iterate``)
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from . import metrics
from .certificate import Certificate, ProblemData, load
from .certificate import check as check_certificate
from .discretize import DiscretePlant, discretize, readonly
from .errors import (
    CertificateError,
    DesignError,
    IdentificationError,
    OptionError,
    ProblemError,
    StructureError,
    StudioError,
    TargetError,
)
from .files import describe
from .io.signals import read_signal_file, read_signals
from .loop import closed_loop_matrix, marginal_modes
from .lti import lsim
from .plant import SymbolicPlant, builder_signal_unit, check_physical, contact_points, symbolic_plant
from .problem import Problem, load_problem
from .signals import MIN_SAMPLES, check_target, iso8608_tracks
from .simulate import Simulation, simulate
from .smc import (
    Controller,
    Design,
    build_controller,
    check_minimum_phase,
    design_laws,
    design_surface,
    surface_from_S,
    with_anti_windup,
)

if TYPE_CHECKING:  # the stages are imported where they run (their numerics load on demand)
    from .acceptance import Assessment
    from .box import Box
    from .certificate import Certificate, CheckResult
    from .export import ControllerExport
    from .feedforward import Drive
    from .identify import IdentifiedModel, Validation
    from .learning import Convergence, Correction, LearningStep
    from .twr import TWRResult
    from .verify import BoxVerification

__all__ = [
    "Target",
    "Identification",
    "Baseline",
    "Results",
    "plant_of",
    "output_units",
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
    "certificate_summary",
    "checked_summary",
    "identify",
    "export",
    "acceptance_of",
    "response_of",
    "assess",
    "Iteration",
    "previous_run",
    "iterate",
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
    model: IdentifiedModel
    validation: Validation
    record: Path


@dataclass(frozen=True)
class Baseline:
    """The drive-file iteration on the system (:class:`studio.twr.TWRResult`) and its comparison with
    each controller's single run (``studio.twr.compare_runs``)."""

    result: TWRResult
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
    drive: Drive
    design: Design | None
    simulations: Mapping[str, Simulation]
    metrics: Mapping[str, Mapping[str, Any]]
    identification: Identification | None = None
    verification: BoxVerification | None = None
    baseline: Baseline | None = None
    comfort: Mapping[str, Any] | None = None
    certificate: Mapping[str, Any] | None = None
    timing: Mapping[str, float] | None = None
    acceptance: Mapping[str, Any] | None = None
    """Per run on the system the :class:`studio.acceptance.Assessment` of ``[acceptance]`` (kind -> value, or
    the reason it could not be judged)."""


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
            units={**dict(zip(sp.input_names, sp.input_units or ())),
                   **dict(zip(sp.output_names, sp.output_units or ()))},
        )
    except IdentificationError as exc:
        raise ProblemError(f"[plant].identify = {spec.identify.name!r}: {exc}") from None
    return Identification(plant=to_discrete_plant(model), model=model, validation=val, record=spec.identify)


def plants_of(problem: Problem, sp: SymbolicPlant,
              identification: Identification | None = None) -> tuple[DiscretePlant, DiscretePlant]:
    """``(model, system)``: the design model (sampled at the nominal values, or identified) and the true
    plant, both sampled with exact ZOH."""
    system = discretize(sp, problem.params_system, problem.ts)
    if identification is not None:
        return identification.plant, system
    return discretize(sp, problem.params_model, problem.ts), system


def output_units(problem: Problem, sp: SymbolicPlant) -> list[str]:
    """The unit of each of the problem's outputs as the plant declares it (``""`` where it declares none)."""
    units = dict(zip(sp.output_names, sp.output_units or ()))
    return [units.get(o, "") for o in problem.outputs]


def target_of(problem: Problem, system: DiscretePlant, *, target_file: str | Path | None = None,
              units: Sequence[str] | None = None,
              progress: Progress = None) -> Target:
    """The target r: a file (``target_file`` or ``[target] kind = 'file'``: CSV or RPC III ``.rsp``/``.tim``,
    channels named as the outputs) or ISO 8608 roads driven through the *system* from rest
    (``kind = 'iso8608'``, one track per drive).

    A file's columns are converted to ``units`` (the outputs' units, :func:`output_units`; None: SI) and a
    file of another sampling time is resampled to ``ts`` (:func:`studio.io.signals.read_signal_file`); what
    was done is in ``info["notes"]`` and said to ``progress``."""
    spec = problem.target
    if target_file is not None or (spec is not None and spec.kind == "file"):
        path = Path(target_file) if target_file is not None else spec.file
        sig = read_signal_file(path, problem.outputs, ts=problem.ts, units=units, resample=True, min_rows=MIN_SAMPLES)
        r = check_target(sig.values, names=problem.outputs, where=path.name)
        for note in sig.notes:
            _say(progress, note)
        info = {"source": "file", "file": str(path), "samples": int(r.shape[0]), "notes": list(sig.notes)}
        return Target(t=readonly(sig.t), r=readonly(r), info=MappingProxyType(info))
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


def refuse_delay_with_laws(problem: Problem) -> None:
    """The sliding-mode laws need rank(CB) = m; a computation delay of k >= 1 samples makes CB = 0 exactly
    (:func:`studio.discretize.delayed`), so a problem with both is refused in its own terms."""
    k = problem.plant.delay_samples
    if k and problem.controller.kinds:
        raise StructureError(
            f"[plant] delay_samples = {k}: the controller's output reaches the plant {k} sample(s) late, so the "
            f"sampled plant has CB = 0 (its first {k} Markov parameter(s) vanish) and the sliding-mode laws, which "
            f"need rank(CB) = m (relative degree one), cannot be designed on it. Run the feed-forward alone on the "
            f"delayed plant ([controller] kinds = []) or design the laws without the delay (delay_samples = 0)")


def design_of(problem: Problem, model: DiscretePlant) -> Design | None:
    """Canonical form, surface, Φ and each requested law (None for a feed-forward-only problem)."""
    refuse_delay_with_laws(problem)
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


def certified_design(problem: Problem, sp: SymbolicPlant, model: DiscretePlant, system: DiscretePlant,
                     target: Target, drive: Drive, *, progress: Progress = None) -> Design:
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
    from .lmi.certify import certify_controller
    from .lmi.synthesis import candidate_designs
    from .noise import bandwidth_candidates, design_bandwidth
    from .verify import pick_design, worst_case_evaluator

    spec = problem.controller
    given = design_laws(model, replace(spec, design="given"), rank_tol=problem.plant.rank_tol)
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
    # covers all the points of [verify]); without [verify.actuator]: that servo is what the model does not know,
    # a question the verification asks of the design, not something the design may tune to
    evaluate = worst_case_evaluator(sp, u_ff, r, ts=ts, box=problem.box, model_params=problem.params_model,
                                    system_params=problem.params_system,
                                    settings=replace(ver, points=("vertices",), actuator=None),
                                    wk_channels=acceleration_outputs(sp))
    surfaces = []
    for rad in CERTIFIED_SURFACE_RADII:
        try:
            surfaces.append(design_surface(cf, radius=rad))
        except StudioError:
            continue
    if not surfaces:
        surfaces = [given.surface]

    def nominal(K):  # VAF on the system; none (NaN: below any floor) for a candidate unstable there
        from .verify import is_unstable

        sim = simulate(system, K, u_ff, r)
        return np.full(r.shape[1], np.nan) if is_unstable(sim.spectral_radius) else metrics.vaf(sim.y, r)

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
    return replace(given, controllers=MappingProxyType(controllers), choices=MappingProxyType(choices))


def drive_of(problem: Problem, model: DiscretePlant, r: np.ndarray) -> Drive:
    """The feed-forward drive for the target ``r`` on the design model (``[feedforward]``)."""
    from .feedforward import feedforward

    spec = problem.feedforward
    kwargs = {}
    if spec.weights is not None:
        w = np.asarray(spec.weights, dtype=float)
        if w.shape != (model.p,):
            raise ProblemError(f"[feedforward].weights has {w.size} entries, the plant has p = {model.p} outputs")
        kwargs["weights"] = np.diag(w)
    return feedforward(model, r, method=spec.method, reg=spec.reg, reg_rate=spec.reg_rate, limits=spec.limits,
                       qp=spec.qp, **kwargs)


def box_of(problem: Problem, sp: SymbolicPlant) -> Box:
    """The problem's parameter box (``[parameters.box]``) as a :class:`Box`; other parameters fixed at
    their model values."""
    from .box import Box

    names = tuple(k for k in sp.param_names if k in problem.box)
    fixed = {k: float(problem.params_model[k]) for k in sp.param_names if k not in problem.box}
    return Box(names, [problem.box[k][0] for k in names], [problem.box[k][1] for k in names],
               [problem.params_model[k] for k in names], fixed)


def single_run_metrics(sim: Simulation, r: np.ndarray, *, Acl: np.ndarray | None = None) -> dict:
    """Per-run figures: VAF per output, RMS error, RMS/peak drive, closed-loop spectral radius and the
    closed-loop eigenvalues on the unit circle (``unit_circle_modes``, [re, im] pairs).

    A loop that is unstable on this plant (:func:`studio.verify.is_unstable` of its spectral radius) has no VAF,
    error or drive figure: those are None, ``unstable`` is True and ``why_no_vaf`` says why (the run grows
    without bound, whatever its first samples show)."""
    from .verify import is_unstable, unstable_words

    marg = marginal_modes(Acl) if Acl is not None else np.zeros(0, complex)
    rho = float(sim.spectral_radius)
    out = {"unit_circle_modes": [[float(z.real), float(z.imag)] for z in marg], "spectral_radius": rho}
    if is_unstable(rho):
        p = np.asarray(r).shape[1]
        return out | {"vaf": [None] * p, "rms_error": [None] * p, "rms_drive": None, "peak_drive": None,
                      "unstable": True,
                      "why_no_vaf": f"{unstable_words(rho)} on the system: the closed loop grows without bound, "
                                    f"no VAF"}
    return out | {
        "vaf": metrics.vaf(sim.y, r).tolist(),
        "rms_error": metrics.rms_error(sim.y, r).tolist(),
        "rms_drive": float(metrics.rms(sim.u).max()),
        "peak_drive": float(metrics.peak(sim.u).max()),
        "unstable": False,
    }


def acceptance_of(problem: Problem, sims: Mapping[str, Simulation], target: Target,
                  metrics: Mapping[str, Mapping] | None = None) -> dict:
    """The acceptance criteria (``[acceptance]``) of each single run on the system: kind ->
    :class:`studio.acceptance.Assessment`, or a string saying why the run cannot be judged (its loop grows on
    the system, ``metrics[kind]["unstable"]``; it diverged; or the record is shorter than the criteria's window)."""
    from .acceptance import assess as assess_response

    out: dict = {}
    for kind, sim in sims.items():
        y = np.asarray(sim.y)
        why = (metrics or {}).get(kind, {}).get("why_no_vaf")
        if why:
            out[kind] = why
            continue
        if not np.isfinite(y).all():
            out[kind] = "the run diverged"
            continue
        try:
            out[kind] = assess_response(y, target.r, ts=problem.ts, spec=problem.acceptance, names=problem.outputs,
                                        band=problem.verify.band)
        except StudioError as exc:
            out[kind] = str(exc)
    return out


def verify_box(problem: Problem, res: Results, *, spectra: str = "shown") -> BoxVerification:
    """The verifier over the parameter box (``[verify]``: points, rig effects) for one run's design,
    target and drive: :class:`studio.verify.BoxVerification` (``spectra``: where the band figures are computed,
    :func:`studio.verify.verify_over_box`)."""
    from .verify import verify_over_box

    controllers = {"ff": None}
    if res.design is not None:
        controllers.update(res.design.controllers)
    return verify_over_box(res.symbolic, controllers, res.drive.u_ff, res.target.r, ts=problem.ts,
                           box=problem.box, model_params=problem.params_model,
                           system_params=problem.params_system, settings=problem.verify,
                           wk_channels=acceleration_outputs(res.symbolic), spectra=spectra)


def baseline_of(problem: Problem, res: Results, *, controller_vaf: Mapping,
                unstable: Mapping | None = None) -> Baseline:
    """The drive-file iteration on the *system* for the run's target (``[baseline]``), with the rig effects
    of ``[verify]`` (noise, actuator limits, nonlinear terms) as the controllers' verification has them,
    compared with each controller's single run (``controller_vaf``: kind -> VAF per output). ``unstable``: kind ->
    why a law has no single run to compare (its loop grows on the system); its comparison entry says so."""
    from .rig import rig_from_settings
    from .twr import compare_runs, rig_runner, twr_baseline

    u_ff = np.asarray(res.drive.u_ff)
    settings = problem.baseline
    if settings.ident_rms is None:
        rms = float(np.sqrt(np.mean(u_ff**2)))
        if rms > 0:
            settings = replace(settings, ident_rms=rms)
    verify = problem.verify
    from .verify import rig_plant

    sp_rig, over = rig_plant(res.symbolic, verify)
    rig = rig_from_settings(verify, sp_rig)
    run_ = (rig_runner(sp_rig, dict(problem.params_system) | over, ts=problem.ts, rig=rig)
            if rig.active or over else None)
    peak_max = None
    if verify.u_min is not None or verify.u_max is not None:
        lo = np.full(res.system.m, np.inf) if verify.u_min is None else -np.asarray(verify.u_min)
        hi = np.full(res.system.m, np.inf) if verify.u_max is None else np.asarray(verify.u_max)
        peak_max = np.minimum(lo, hi)
    result = twr_baseline(res.system, np.asarray(res.target.r), settings=settings, run=run_, peak_max=peak_max,
                          rate_max=verify.rate_max)
    vafs = {k: [float(x) for x in v] for k, v in controller_vaf.items()}
    comparison = {k: {"controller_vaf": None, "iterations": None, "unstable": why}
                  for k, why in (unstable or {}).items()}
    comparison |= compare_runs(result, vafs)
    return Baseline(result=result, comparison=MappingProxyType(comparison),
                    single_run_vaf=MappingProxyType(vafs))


def comfort_of(problem: Problem, res: Results, *, band: tuple[float, float] | None = None) -> dict:
    """:class:`studio.comfort.TrackingMetrics` of each single run on the system (kind -> metrics); a law unstable
    on the system has none (its run grows without bound, :func:`single_run_metrics`)."""
    from .comfort import tracking_metrics

    wk = acceleration_outputs(res.symbolic)
    r = np.asarray(res.target.r)
    return {k: tracking_metrics(np.asarray(s.y), r, np.asarray(s.u), problem.ts, band=band, wk_channels=wk)
            for k, s in res.simulations.items() if not res.metrics[k].get("unstable")}


def run(problem: Problem, *, target_file: str | Path | None = None, verify: bool = False, baseline: bool = False,
        certificate: str | Path | None = None, progress: Progress = None) -> Results:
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
    from .verify import unstable_words

    t0 = time.perf_counter()
    timing = {}
    sp = plant_of(problem)
    ident = None
    if problem.plant.identify is not None:
        _say(progress, "identifying the design model from the record")
        ident = identification_of(problem, sp)
    model, system = plants_of(problem, sp, ident)
    refuse_delay_with_laws(problem)
    if problem.controller.kinds:  # what the method needs of the plant, before the target and the drive
        from .structure import canonical_form

        check_minimum_phase(canonical_form(model.A, model.B, model.C, tol=problem.plant.rank_tol))
    target = target_of(problem, system, target_file=target_file, units=output_units(problem, sp),
                       progress=progress)
    _say(progress, "feed-forward drive")
    drive = drive_of(problem, model, target.r)
    if uses_certified_design(problem):
        design = certified_design(problem, sp, model, system, target, drive, progress=progress)
    else:
        _say(progress, "designing the sliding-mode laws")
        design = design_of(problem, model)
    sims = {"ff": simulate(system, None, drive.u_ff, target.r)}
    controllers = design.controllers if design is not None else {}
    check_loops_stable(controllers, model)
    for kind, ctrl in controllers.items():
        sims[kind] = simulate(system, ctrl, drive.u_ff, target.r)
    mets = {
        k: single_run_metrics(s, target.r, Acl=closed_loop_matrix(system.A, system.B, system.C, controllers.get(k)))
        for k, s in sims.items()
    }
    if controllers:
        _say(progress, "actuator margins")
        mets = {k: (v | {"actuator_margin": margin_of(problem, sp, controllers[k])} if k in controllers else v)
                for k, v in mets.items()}
    timing["design_and_runs"] = time.perf_counter() - t0
    res = Results(problem=problem, symbolic=sp, model=model, system=system, target=target, drive=drive,
                  design=design, simulations=MappingProxyType(sims), metrics=MappingProxyType(mets),
                  identification=ident, acceptance=MappingProxyType(acceptance_of(problem, sims, target, mets)))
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
            i_sys = ver.labels.index("system")
            single = {k: ver.metrics[k].vaf[i_sys] for k in ver.metrics if not ver.unstable(k)[i_sys]}
            grows = {k: f"{unstable_words(ver.spectral_radius[k][i_sys])} on the system: no single run to compare"
                     for k in ver.metrics if k not in single}
            extra["baseline"] = baseline_of(problem, res, controller_vaf=single, unstable=grows)
            timing["baseline"] = time.perf_counter() - t1
    if certificate is not None:
        extra["certificate"] = certificate_summary(problem, sp, certificate)
    timing["total"] = time.perf_counter() - t0
    return replace(res, timing=MappingProxyType(timing), **extra)


def margin_of(problem: Problem, sp: SymbolicPlant, controller: Controller) -> dict:
    """:func:`studio.verify.actuator_margin` of one law at the model, the system and the box corners: at the ends
    of the box's ``zeta_act`` (else its model value, else 0.5 and 0.9), with the plant's delay, down from the
    lowest ``f_act`` of the box (else its model value, else 1000 Hz); the delay margin with the plant's own
    actuator (ideal or as modelled)."""
    from .box import box_points
    from .verify import actuator_margin

    pts = [dict(problem.params_model), dict(problem.params_system)] + box_points(problem.box, problem.params_model,
                                                                                  kind="vertices")
    if "zeta_act" in problem.box:
        zetas = tuple(problem.box["zeta_act"])
    elif "zeta_act" in problem.params_model:
        zetas = (float(problem.params_model["zeta_act"]),)
    else:
        zetas = (0.5, 0.9)
    if "f_act" in problem.box:
        anchor = float(problem.box["f_act"][0])
    else:
        anchor = float(problem.params_model["f_act"]) if "f_act" in problem.params_model else None
    return actuator_margin(sp, controller, pts, ts=problem.ts, zetas=zetas, delay=problem.plant.delay_samples,
                           f_anchor=anchor)


def check_loops_stable(controllers: Mapping, model: DiscretePlant) -> None:
    """Refuse laws whose loop grows on their own design model (spectral radius above 1 beyond the invariant
    z = 1 modes, by more than 1e-9), before any run: a design that cannot be met (exit 3). A stable sliding
    motion does not make the loop stable: on a plant with a servo actuator the reaching dynamics couple the
    unmeasured states back into sigma (:mod:`studio.smc`, "The actuator"). A law stable on the model but growing
    on the system (or at a point of the box) is a finding of the verification, not a failure of the design: the
    run completes and its tables read UNSTABLE with the radius there (:func:`studio.verify.is_unstable`)."""
    bad = []
    for kind, ctrl in controllers.items():
        rho = float(np.abs(np.linalg.eigvals(closed_loop_matrix(model.A, model.B, model.C, ctrl))).max())
        if rho > 1.0 + 1e-9:
            bad.append(f"{kind} at [parameters.model]: spectral radius {rho:.4g}")
    if bad:
        raise DesignError(f"the closed loop grows: {'; '.join(bad)}. Its run would diverge; choose another surface "
                          f"(radius), Phi or observer, use design = 'certified', or measure more outputs")


# ------------------------------------------------------------------------------------------ certificates


def certify(problem: Problem, *, kinds: Sequence[str] | None = None, method: str = "pdlf",
            counts: Sequence[int] | None = None, gamma_max: float = 2.0,
            find_gamma: bool = True, design: Design | None = None, synthesize: bool = False,
            max_nodes: int | None = None, workers: int | None = None, progress: Progress = None) -> Certificate:
    """The certificate (:class:`studio.certificate.Certificate`) of every controller of a problem over its box.

    The entries are built by :mod:`studio.lmi`; the document is issued and parsed strictly here
    (:meth:`~studio.certificate.Certificate.issue`), so what is returned and written is what the checker reads.

    The laws are certified in parallel processes where cores are idle (``workers``,
    :func:`studio.lmi.certify.certify_controllers`). With ``synthesize``, each controller entry also carries
    ``designs``: the paper's hand-picked design, the problem file's pole-placement design and the
    LMI-synthesised one (:func:`studio.lmi.synthesis.add_designs`), each certified over the same box
    (``strict``, ``rate``, ``gamma``, proofs, S, Φ, L). The laws certified are those of the problem's design as
    ``studio run`` makes it (the certified design where the problem asks for it).
    """
    from .lmi import solver_versions
    from .lmi.certify import DEFAULT_MAX_NODES, certify_controllers, controller_record

    t0 = time.perf_counter()
    if not problem.controller.kinds and design is None:
        raise ProblemError(f"{problem.name} designs no feedback law ([controller] kinds = []): there is nothing to "
                           f"certify; `studio run` verifies its feed-forward drive")
    refuse_delay_with_laws(problem)
    sp = plant_of(problem)
    ident = identification_of(problem, sp) if problem.plant.identify is not None else None
    model, system = plants_of(problem, sp, ident)
    if design is None:
        if uses_certified_design(problem):
            target = target_of(problem, system, units=output_units(problem, sp))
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
        "problem_hash": problem.file_hash or None,  # a problem built in memory has no file to hash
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
    cert = Certificate.issue(out)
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
    sp = sp if sp is not None else plant_of(problem)
    ident = identification_of(problem, sp) if problem.plant.identify is not None else None
    model, _ = plants_of(problem, sp, ident)
    design = design_of(problem, model)
    rebuild = None
    if design is not None and uses_certified_design(problem):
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
        try:
            what = f"is {describe(path.stat().st_mode)}, not a regular file" if path.exists() else "does not exist"
        except OSError:
            what = "cannot be read"
        return None, (f"the problem file {pf} named by the certificate {what}, so the plant cannot be re-derived "
                      f"and the claims cannot be checked against the problem; restore it, or check the stored data "
                      f"only with --no-rebuild")
    return path, None


def check(certificate: str | Path | Mapping[str, Any] | Certificate, *, rebuild: bool | None = None,
          problem: Problem | None = None) -> CheckResult:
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

    if isinstance(certificate, Certificate):
        cert = certificate.document()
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


def certificate_summary(problem: Problem, sp: SymbolicPlant, path: str | Path) -> dict:
    """What a report shows of a certificate beside a run: only one that checks against *this* problem.

    The certificate is re-checked against the run's problem (not the file it names); a forged one (a claim
    not re-derived), a foreign one (issued for another problem file) or a stale one (the problem file changed
    since) is refused, with the reason (``valid`` False, ``reason``). Valid: the format, digest, verdict and
    per controller the headline numbers and the words of what is proven (``statement``, ``reason``,
    ``next_step``), all as the checker derived them (:class:`studio.certificate.LawResult`; ``unit_circle_mode``
    is True when the proofs deflate z = 1 directions): no text of the certificate file is passed on.
    """
    path = Path(path)
    try:
        cert = load(path)
        res = check(cert, problem=problem)
    except (StudioError, OSError) as exc:  # unreadable or malformed: not embedded, with the reason
        return {"file": str(path), "valid": False, "reason": str(exc)}
    return checked_summary(cert, res, path)


def checked_summary(cert: Mapping | Certificate, res: CheckResult, path: str | Path) -> dict:
    """:func:`certificate_summary` of a certificate ``cert`` (as in the file ``path``) already checked against
    the run's problem (``res``: the :class:`~studio.certificate.CheckResult` of ``check(cert, problem=...)``)."""
    out: dict = {"file": str(path)}
    out["verdict"] = res.verdict
    out["valid"] = bool(res.valid)
    if not res.valid:
        out["reason"] = "; ".join(str(f) for f in res.failures[:3]) + (
            f" (and {len(res.failures) - 3} more)" if len(res.failures) > 3 else "")
        return out
    cert = cert.document() if hasattr(cert, "document") else cert  # a Certificate record or its JSON object
    out["format"] = cert.get("format")  # checked: the format the checker reads
    out["digest"] = cert.get("digest")  # checked: the digest of the content
    out["controllers"] = {  # only what the checker derived (studio.certificate.LawResult), never the file's text
        law.label: {"method": law.method, "strict": law.strict, "rate": law.rate,
                    "complement_rate": law.complement_rate, "gamma": law.gamma, "unit_circle_mode": law.deflated,
                    "statement": law.statement, "reason": law.reason, "next_step": law.next_step}
        for law in res.laws if "/" not in law.label
    }
    return out


# ------------------------------------------------------------------------------------------ identification


def identify(record: str | Path, *, inputs: Sequence[str], outputs: Sequence[str], ts: float | None = None,
             validation: str | Path | None = None, order: int | None = None, horizon: int | None = None,
             method: str = "moesp", feedthrough: str = "auto", blocking_zeros: Sequence[complex] = (),
             progress: Progress = None) -> tuple[IdentifiedModel, Validation]:
    """``(IdentifiedModel, Validation)`` from a noise-run record (``studio identify``); signals named as the
    builders name theirs are expected in their units (:func:`studio.plant.builder_signal_unit`: a header unit
    such as ``x_0 [mm]`` is converted, one of another kind refused). With ``ts``, a uniform record of another
    step is resampled to ``ts`` (without, the record's own step is used); what the readers did (units
    converted, columns ignored, resampled) is said to ``progress``."""
    from .io.identification import identify_record

    units = {n: builder_signal_unit(n) for n in [*inputs, *outputs] if builder_signal_unit(n)}
    return identify_record(record, inputs=inputs, outputs=outputs, ts=ts, validation=validation, order=order,
                           horizon=horizon, method=method, feedthrough=feedthrough,
                           blocking_zeros=tuple(blocking_zeros), units=units, resample=ts is not None,
                           progress=progress)


# ------------------------------------------------------------------------------------------ export


def export(problem: Problem, folder: str | Path, *, kinds: Sequence[str] | None = None,
           progress: Progress = None) -> dict[str, ControllerExport]:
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


# ------------------------------------------------------------------------------------------ measured runs


def response_of(problem: Problem, path: str | Path, target: Target) -> np.ndarray:
    """The response measured on the rig (CSV ``t,<outputs>`` or RPC III), checked against the run's target:
    the problem's output channels, its sampling time, finite values and as many samples as the target.

    Raises
    ------
    TargetError
        Missing channels, another sampling time, NaN/inf, or a record shorter or longer than the target.
    """
    path = Path(path)
    _, y, _ = read_signals(path, problem.outputs, ts=problem.ts, min_rows=MIN_SAMPLES)
    bad = ~np.isfinite(y)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise TargetError(f"{path.name}: {int(bad.sum())} NaN/inf value(s), the first at sample {k} of "
                          f"{problem.outputs[j]!r}; a measured response must be complete: repeat the run or cut "
                          f"the record")
    N = np.asarray(target.r).shape[0]
    if y.shape[0] != N:
        raise TargetError(f"{path.name} holds {y.shape[0]} samples, the target {N} ({N * problem.ts:g} s at ts = "
                          f"{problem.ts:g} s); give the response recorded while the whole drive was played, "
                          f"sample by sample from its start")
    return readonly(y)


def assess(problem: Problem, response: str | Path, *, target_file: str | Path | None = None
           ) -> tuple[Assessment, Target, np.ndarray]:
    """``(Assessment, Target, y)``: the acceptance criteria of ``[acceptance]`` (:mod:`studio.acceptance`)
    on a measured response file against the problem's target (or ``target_file``)."""
    from .acceptance import assess as assess_response

    sp = plant_of(problem)
    ident = identification_of(problem, sp) if problem.plant.identify is not None else None
    _, system = plants_of(problem, sp, ident)
    target = target_of(problem, system, target_file=target_file)
    y = response_of(problem, response, target)
    result = assess_response(y, target.r, ts=problem.ts, spec=problem.acceptance, names=problem.outputs,
                             band=problem.verify.band)
    return result, target, y


@dataclass(frozen=True)
class Iteration:
    """One learning update (``studio iterate``): the run it learned from and the next drive.

    ``index``: 1 for the update after the first run, k after run k. ``previous``: the previous folder's
    results.json (a mapping). ``measured`` / ``predicted``: :class:`studio.acceptance.Assessment` of the
    measured response and of the one the model predicts for the next drive. ``step``: the
    :class:`studio.learning.LearningStep`; ``convergence``: the :class:`studio.learning.Convergence`
    statement; ``correction``: the :class:`studio.learning.Correction` from the run's FRF.
    """

    problem: Problem
    symbolic: SymbolicPlant
    index: int
    law: str
    controller: Controller
    target: Target
    u: np.ndarray
    y: np.ndarray
    step: LearningStep
    convergence: Convergence
    correction: Correction
    measured: Assessment
    predicted: Assessment
    consistency: np.ndarray
    previous: Mapping[str, Any]
    previous_dir: Path
    response_file: Path


#: the model's response to the previous drive must explain at least this VAF (percent, every output) of the
#: measured response: below it the response was not recorded while that drive was played
CONSISTENCY_VAF = 50.0


def _best_law(prev: Mapping) -> str:
    """The law a previous run names: an iteration's law, else the run's best certified law (the one with the
    highest lowest VAF on the rig, or the ideal system), else the best law."""
    it = prev.get("iteration")
    if isinstance(it, Mapping) and isinstance(it.get("law"), str):
        return it["law"]
    rows = {k: v for k, v in dict(prev.get("headline") or {}).items() if k != "ff" and isinstance(v, Mapping)}
    if not rows:
        raise ProblemError("the previous run has no feedback law (results.json names none); studio iterate learns "
                           "the feed-forward of a law in the loop: give --law KIND")

    def score(row):
        v = row.get("rig") or row.get("ideal") or []
        v = [x for x in v if isinstance(x, (int, float))]
        return min(v) if v else -np.inf

    certified = [k for k, v in rows.items() if v.get("certified") is True]
    pool = certified or list(rows)
    return max(pool, key=lambda k: score(rows[k]))


def previous_run(problem: Problem, folder: str | Path, *, law: str | None = None
                 ) -> tuple[dict[str, Any], np.ndarray, str, Controller]:
    """``(results, u_ff (N, m), law, controller)`` of a ``studio run`` or ``studio iterate`` output folder,
    checked: it belongs to this very problem file, its drive.csv is the one its results.json lists (SHA-256)
    and the law is one the run had in the loop (rebuilt from its stored state space: the controller is
    unchanged)."""
    import hashlib
    import json

    folder = Path(folder)
    res_path = folder / "results.json"
    drive_path = folder / "drive.csv"
    if not res_path.is_file() or not drive_path.is_file():
        raise ProblemError(f"--previous {str(folder)!r} holds no results.json and drive.csv: give the output folder of "
                           f"`studio run` or of an earlier `studio iterate`")
    try:
        prev = json.loads(res_path.read_text())
    except (OSError, ValueError) as exc:
        raise ProblemError(f"{res_path} cannot be read as JSON ({exc}); give an output folder studio wrote") from None
    if not isinstance(prev, dict):
        raise ProblemError(f"{res_path} is not a results.json of studio")
    sha = (prev.get("provenance") or {}).get("problem_sha256")
    if sha != problem.file_hash:
        raise ProblemError(f"--previous {str(folder)!r} was written for another problem file (or this file changed "
                           f"since): its results.json names problem {prev.get('problem')!r} with SHA-256 "
                           f"{str(sha)[:12]}..., this file has {problem.file_hash[:12]}...; iterate on the folder of "
                           f"this problem's run")
    digest = (prev.get("files") or {}).get("drive.csv")
    if digest != hashlib.sha256(drive_path.read_bytes()).hexdigest():
        raise ProblemError(f"{drive_path} is not the drive its results.json lists (SHA-256 differs): the drive was "
                           f"edited or replaced after the run; restore it or run `studio run` again")
    sp_inputs = list(prev.get("inputs") or [])
    _, u, _ = read_signals(drive_path, sp_inputs, ts=problem.ts, min_rows=MIN_SAMPLES)
    law = law or _best_law(prev)
    ctrl = (prev.get("controllers") or {}).get(law)
    laws = (prev.get("design") or {}).get("laws") or {}
    if not isinstance(ctrl, Mapping) or not ctrl.get("lti") or law not in laws:
        have = [k for k, v in dict(prev.get("controllers") or {}).items() if isinstance(v, Mapping) and v.get("lti")]
        raise ProblemError(f"--law {law!r}: the previous run had {have or 'no law'} in the loop; give one of them")
    lti = ctrl["lti"]
    m, p = len(sp_inputs), len(problem.outputs)
    nc = len(lti["A"])
    try:
        K = Controller(kind=law, Ak=np.array(lti["A"], float).reshape(nc, nc),
                       Bk=np.array(lti["B"], float).reshape(nc, p), Ck=np.array(lti["C"], float).reshape(m, nc),
                       Dk=np.array(lti["D"], float).reshape(m, p), Ts=problem.ts,
                       S=np.array(laws[law]["S"], float), Phi=np.array(laws[law]["Phi"], float))
    except (ValueError, TypeError, KeyError, StudioError) as exc:
        raise ProblemError(f"{res_path}: the law {law!r} cannot be rebuilt from its stored state space "
                           f"({exc})") from None
    return prev, readonly(u), law, K


def iterate(problem: Problem, previous: str | Path, response: str | Path, *, law: str | None = None,
            target_file: str | Path | None = None, progress: Progress = None) -> Iteration:
    """The next feed-forward drive from the response measured while the previous folder's drive was played
    with ``law`` in the loop (norm-optimal ILC on the closed loop, :mod:`studio.learning`); the controller is
    unchanged. Raises :class:`~studio.errors.TargetError` for a response that is not of that run (channels,
    sampling time, NaN, length, or one the model's response to the drive does not explain)."""
    from .acceptance import assess as assess_response
    from .box import box_points
    from .learning import band_limit, choose_reg, correction_of_run, learning_step, loop_frf_from_run, loop_model
    from .twr import iteration_band

    prev, u, law, K = previous_run(problem, previous, law=law)
    sp = plant_of(problem)
    ident = identification_of(problem, sp) if problem.plant.identify is not None else None
    model, system = plants_of(problem, sp, ident)
    target = target_of(problem, system, target_file=target_file)
    r = np.asarray(target.r)
    if u.shape[0] != r.shape[0]:
        raise ProblemError(f"the previous drive has {u.shape[0]} samples, the target {r.shape[0]}: the folder was "
                           f"written for another target; pass the run's --target")
    y = np.asarray(response_of(problem, response, target))
    model_loop = loop_model(model, K)
    # a response recorded while another drive was played is not explained by the model's response to this one
    expected = simulate(model, K, u, r).y
    consistency = metrics.vaf(y, np.asarray(expected))
    if not np.all(consistency >= CONSISTENCY_VAF):
        j = int(np.argmin(consistency))
        raise TargetError(f"{Path(response).name} does not belong to the drive of {Path(previous).name}: the model's "
                          f"response to that drive with {law} in the loop explains only {consistency[j]:.1f} % of "
                          f"{problem.outputs[j]!r} (at least {CONSISTENCY_VAF:g} % expected); give the response "
                          f"measured while {Path(previous) / 'drive.csv'} was played")
    Q = np.diag(1.0 / np.maximum(np.var(r, axis=0), np.finfo(float).tiny))
    spec = problem.baseline
    band = spec.band or iteration_band(r, problem.ts, power=spec.band_power)
    _say(progress, "the closed loop's FRF from the run")
    data = loop_frf_from_run(K, u, y, r, ts=problem.ts)
    corr = correction_of_run(model_loop, data, Q=Q, band=band)
    pts = [problem.params_model, problem.params_system] + (
        box_points(problem.box, problem.params_model, kind="vertices") if problem.box else [])
    loops = [loop_model(discretize(sp, pt, problem.ts), K) for pt in pts]
    _say(progress, f"convergence over the box ({len(loops)} points)")
    conv = choose_reg(model_loop, loops, Q=Q, band=corr.band, data=data, correction=corr,
                      error=band_limit(r - y, problem.ts, corr.band))
    _say(progress, "the learning step (Riccati recursion of the closed loop)")
    step = learning_step(model_loop, u, y, r, Q=Q, reg=conv.reg, band=corr.band, correction=corr)
    names = problem.outputs
    measured = assess_response(y, r, ts=problem.ts, spec=problem.acceptance, names=names, band=problem.verify.band)
    predicted = assess_response(np.asarray(step.y_pred), r, ts=problem.ts, spec=problem.acceptance, names=names,
                                band=problem.verify.band)
    it = prev.get("iteration") if isinstance(prev.get("iteration"), Mapping) else None
    index = int(it["index"]) + 1 if it and isinstance(it.get("index"), int) else 1
    return Iteration(problem=problem, symbolic=sp, index=index, law=law, controller=K, target=target,
                     u=readonly(u), y=readonly(y), step=step, convergence=conv, correction=corr, measured=measured,
                     predicted=predicted, consistency=readonly(consistency), previous=MappingProxyType(prev),
                     previous_dir=Path(previous), response_file=Path(response))
