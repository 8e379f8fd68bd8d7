"""Stage *load*: a TOML problem file -> a validated, immutable :class:`Problem` with typed sections.

Every section of the file becomes one frozen dataclass (:class:`PlantSpec`, :class:`ParameterSpec`,
:class:`TargetSpec`, :class:`FeedforwardSpec` with :class:`LimitsSpec` and :class:`QPOptions`,
:class:`ControllerSpec` with :class:`SurfaceSpec` and :class:`ObserverSpec`, :class:`IdentificationSpec`,
:class:`VerifySpec` with :class:`NonlinearSpec` and :class:`VerifyActuatorSpec`, :class:`BaselineSpec`).
The dataclass *is* the schema:
each key of the file is a field, its default is the field's default (defined here and nowhere else),
and its meaning is the field's ``doc`` metadata, which ``problems/README.md`` documents (a test checks
that every key is documented). Unknown keys are rejected with the list of allowed ones; types, ranges
and cross-section consistency are checked here, so later stages can trust what they get.

Studies vary a problem with :func:`dataclasses.replace` on these values (``studio.sweep``), never by
editing TOML dictionaries. Only the orchestration layer (:mod:`studio.pipeline`) reads a
:class:`Problem`; every stage below it takes the typed section it needs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from .errors import ProblemError

__all__ = [
    "CONTROLLER_KINDS",
    "ROAD_CLASSES",
    "PlantSpec",
    "ParameterSpec",
    "TargetSpec",
    "LimitsSpec",
    "QPOptions",
    "FeedforwardSpec",
    "SurfaceSpec",
    "ObserverSpec",
    "ControllerSpec",
    "IdentificationSpec",
    "NonlinearSpec",
    "VerifyActuatorSpec",
    "VerifySpec",
    "BaselineSpec",
    "Problem",
    "SECTIONS",
    "load_problem",
    "parse_problem",
    "section_keys",
    "FrozenMap",
]

Kind = Literal["smc", "smc_de", "smc_seo"]
#: the three sliding-mode laws of the paper: direct (19), disturbance estimator (21)-(22), observer (23)-(24)
CONTROLLER_KINDS: tuple[str, ...] = get_args(Kind)
#: ISO 8608 road classes (the geometric-mean PSD of each lives in studio.signals)
ROAD_CLASSES = ("A", "B", "C", "D", "E", "F", "G", "H")
BOX_POINT_KINDS = ("vertices", "grid", "random")
#: largest number of samples of a synthetic record (target, identification run): 10 h at 200 Hz, ~0.6 GB per
#: channel of the verifier's work arrays; checked before anything is allocated
MAX_SAMPLES = 7_200_000
#: actuator models a builder's drives can be given (``[plant] actuator``, studio.plant.with_actuator): ``"ideal"``
#: (the drive is the base displacement itself) or ``"servo"`` (a second-order displacement servo in front of each)
ACTUATORS = ("ideal", "servo")
#: largest model order accepted (states of a plant given as matrices)
MAX_STATES = 200


def _key(default: Any = dataclasses.MISSING, *, doc: str, toml: str | None = None):
    """A field that is a key of the problem file: its default and its documentation, in one place."""
    meta = {"doc": doc, "toml": toml}
    if isinstance(default, (list, dict, set)):
        raise TypeError("problem keys must have immutable defaults")  # programming error, not user input
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def section_keys(cls) -> dict[str, str]:
    """``{toml key: doc}`` of a section dataclass (the allowed keys of that table)."""
    return {(f.metadata.get("toml") or f.name): f.metadata["doc"] for f in dataclasses.fields(cls)
            if "doc" in f.metadata}


# ------------------------------------------------------------------------------------------ values


class FrozenMap(Mapping):
    """A read-only, hashable, picklable mapping (section values travel to sweep workers by pickle,
    which ``types.FrozenMap`` does not support)."""

    __slots__ = ("_d",)

    def __init__(self, data=()):
        object.__setattr__(self, "_d", dict(data))

    def __getitem__(self, key):
        return self._d[key]

    def __iter__(self):
        return iter(self._d)

    def __len__(self):
        return len(self._d)

    def __hash__(self):
        return hash(tuple(sorted((k, _hashable(v)) for k, v in self._d.items())))

    def __eq__(self, other):
        return isinstance(other, Mapping) and dict(self._d) == dict(other)

    def __setattr__(self, name, value):
        raise AttributeError("FrozenMap is read-only")

    def __repr__(self):
        return f"FrozenMap({self._d!r})"

    def __reduce__(self):
        return (FrozenMap, (self._d,))


def _hashable(v):
    if isinstance(v, (list, tuple)):
        return tuple(_hashable(x) for x in v)
    if isinstance(v, Mapping):
        return tuple(sorted((k, _hashable(x)) for k, x in v.items()))
    return v



def _check_keys(table: Mapping, allowed, where: str):
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ProblemError(f"unknown key(s) {unknown} in {where}; allowed keys: {sorted(allowed)}")


def _table(v, where) -> dict:
    if not isinstance(v, dict):
        raise ProblemError(f"{where} must be a table, got {type(v).__name__} ({v!r:.60})")
    return v


def _number(v, where, *, positive=False, nonneg=False, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ProblemError(f"{where} must be a finite number, got {v!r:.60}")
    x = float(v)
    if positive and not x > 0:
        raise ProblemError(f"{where} must be positive, got {v!r}")
    if nonneg and not x >= 0:
        raise ProblemError(f"{where} must be >= 0, got {v!r}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ProblemError(f"{where} = {v!r} must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise ProblemError(f"{where} = {v!r} must be {'<' if hi_open else '<='} {hi}")
    return x


def _integer(v, where, *, lo=None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ProblemError(f"{where} must be an integer, got {v!r:.60}")
    if lo is not None and v < lo:
        raise ProblemError(f"{where} = {v} must be >= {lo}")
    return int(v)


def _string(v, where, *, choices=None) -> str:
    if not isinstance(v, str):
        raise ProblemError(f"{where} must be a string, got {type(v).__name__} ({v!r:.60})")
    if choices is not None and v not in choices:
        raise ProblemError(f"{where} = {v!r} is not allowed; choose from {list(choices)}")
    return v


def _bool(v, where) -> bool:
    if not isinstance(v, bool):
        raise ProblemError(f"{where} must be true or false, got {v!r:.60}")
    return v


def _names(v, where, *, nonempty=True) -> tuple[str, ...]:
    if not isinstance(v, list) or (nonempty and not v) or not all(isinstance(x, str) and x for x in v):
        raise ProblemError(f"{where} must be a {'non-empty ' if nonempty else ''}list of names, got {v!r:.80}")
    if len(set(v)) != len(v):
        raise ProblemError(f"{where} has repeated names: {v}")
    return tuple(v)


def _numbers(v, where, *, length=None, positive=False, nonneg=False, allow_inf=False) -> tuple[float, ...]:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v]
    if not isinstance(v, list) or not v:
        raise ProblemError(f"{where} must be a list of numbers, got {v!r:.80}")
    out = []
    for i, x in enumerate(v):
        w = f"{where}[{i}]"
        if allow_inf and isinstance(x, float) and math.isinf(x) and x > 0:
            out.append(x)
            continue
        out.append(_number(x, w, positive=positive, nonneg=nonneg))
    if length is not None and len(out) != length:
        raise ProblemError(f"{where} has {len(out)} entries, expected {length}")
    return tuple(out)


def _band(v, where) -> tuple[float, float]:
    lo, hi = _numbers(v, where, length=2, nonneg=True)
    if not lo < hi:
        raise ProblemError(f"{where} = {list(v)} must be [lo, hi] Hz with lo < hi")
    return (lo, hi)


def _matrix(v, where) -> tuple:
    if not isinstance(v, list) or not v or not all(isinstance(r, list) for r in v):
        raise ProblemError(f"{where} must be a list of rows (a list of lists), got {v!r:.80}")
    for i, row in enumerate(v):
        for j, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float, str)):
                raise ProblemError(f"{where}[{i}][{j}] must be a number or an expression string, got {x!r:.60}")
    return tuple(tuple(r) for r in v)


def _number_matrix(v, where) -> tuple:
    rows = _matrix(v, where)
    width = len(rows[0])
    for i, r in enumerate(rows):
        if len(r) != width:
            raise ProblemError(f"{where}: row {i} has {len(r)} entries, row 0 has {width}; rows must be equal")
    return tuple(tuple(_number(x, f"{where}[{i}][{j}]") for j, x in enumerate(r)) for i, r in enumerate(rows))


# ------------------------------------------------------------------------------------------ sections


@dataclass(frozen=True)
class PlantSpec:
    """``[plant]``: where the model comes from and what is measured."""

    outputs: tuple = _key(doc="output names, one per measured channel (p >= m)")
    ts: float = _key(doc="sampling time in seconds (exact zero-order hold)")
    builder: str | None = _key(None, doc="name of a built-in model, e.g. 'quarter_car' (or give A, B, C)")
    states: tuple | None = _key(None, doc="state names (matrix form)")
    inputs: tuple | None = _key(None, doc="input names (matrix form; record columns of the drives with identify)")
    A: tuple | None = _key(None, doc="continuous-time A: rows of numbers or expressions of the parameters")
    B: tuple | None = _key(None, doc="continuous-time B")
    C: tuple | None = _key(None, doc="output matrix C (y = C x)")
    discrete: Mapping | None = _key(None, doc="the plant as discrete-time matrices {A, B, C, D} at ts (what `studio "
                                              "identify` writes), instead of a builder or A, B, C")
    output_quantities: tuple | None = _key(None, doc="physical quantity of each output (matrix form; a builder "
                                                 "declares its own): displacement, velocity, acceleration, angle, "
                                                 "angular_velocity, angular_acceleration, force or other")
    output_units: tuple | None = _key(None, doc="unit of each output (default: the SI unit of its quantity)")
    input_quantities: tuple | None = _key(None, doc="physical quantity of each input (matrix form)")
    input_units: tuple | None = _key(None, doc="unit of each input (default: the SI unit of its quantity)")
    rank_tol: float | None = _key(None, doc="absolute tolerance of rank decisions (zeros, canonical form)")
    actuator: str = _key("ideal", doc="actuator in front of each drive of a builder: 'ideal' (the drive is the base "
                                      "displacement) or 'servo' (second-order displacement servo, parameters "
                                      "f_act in Hz and zeta_act)")
    actuator_parameters: str = _key("shared", doc="'shared' (one pair f_act, zeta_act for all drives) or "
                                                  "'per_drive' (f_act_<drive>, zeta_act_<drive>, e.g. f_act_fl)")
    delay_samples: int = _key(0, doc="computation delay: the controller's output is applied this many samples late "
                                     "(k extra states of the sampled plant)")
    identify: Path | None = _key(None, doc="CSV record (header t, inputs, outputs) the design model is identified "
                                      "from, path relative to the problem file; the builder/matrices then give "
                                      "the verified system")

    @property
    def source(self) -> str:
        """``"builder"``, ``"matrices"`` or ``"discrete"``."""
        if self.discrete is not None:
            return "discrete"
        return "builder" if self.builder is not None else "matrices"


@dataclass(frozen=True)
class ParameterSpec:
    """``[parameters]``: nominal (design) values, the true specimen, the uncertainty box, units."""

    model: Mapping = _key(doc="nominal parameter values the design uses")
    system: Mapping = _key(None, doc="true parameter values the verifier simulates (default: model)")
    box: Mapping = _key(None, doc="name = [lo, hi] per uncertain parameter (default: spanned by model and system)")
    units: Mapping = _key(None, doc="name = unit string, for reports")


@dataclass(frozen=True)
class TargetSpec:
    """``[target]``: a synthetic ISO 8608 road driven through the system, or a measured file."""

    kind: Literal["iso8608", "file"] = _key(doc="'iso8608' (synthetic road through the system) or 'file' (CSV)")
    road_class: str | None = _key(None, doc="ISO 8608 class A..H")
    speed: float | None = _key(None, doc="vehicle speed, m/s")
    length: float | None = _key(None, doc="record length, s")
    seed: int | None = _key(None, doc="random seed of the road phases")
    taper: float = _key(1.0, doc="fade in/out at both ends, s")
    n_min: float = _key(0.011, doc="lowest spatial frequency, cycles/m")
    n_max: float = _key(2.83, doc="highest spatial frequency, cycles/m")
    file: Path | None = _key(None, doc="CSV target, path relative to the problem file (kind = 'file')")
    wheelbase: float | None = _key(None, doc="distance from the front to the rear axle, m (multi-post rigs; default: "
                                             "the builder's a_f + a_r)")
    track: float | None = _key(None, doc="distance between the left and right wheels, m (four-poster; default: "
                                         "the builder's 2 t_f)")
    positions: tuple | None = _key(None, doc="road contact point of each drive, [[x, y], ...] in m: x behind the "
                                             "front axle, y to the left (default: from the builder's geometry)")


@dataclass(frozen=True)
class LimitsSpec:
    """The drive bounds of ``[feedforward.limits]`` (drive units; one number or one per input)."""

    displacement: tuple | None = _key(None, doc="|u| bound")
    velocity: tuple | None = _key(None, doc="|du/dt| bound")
    acceleration: tuple | None = _key(None, doc="|d2u/dt2| bound")

    def as_mapping(self) -> dict:
        """``{kind: bounds}`` of the bounds given (``studio.feedforward.normalize_limits``)."""
        return {k: list(v) for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True)
class QPOptions:
    """The QP options written in ``[feedforward.limits]`` beside the bounds."""

    qp_solver: str = _key("riccati_ipm", doc="riccati_ipm (default: interior point over the whole horizon, one "
                                             "Riccati recursion per iteration), or osqp, proxqp, qrqp (windowed QP)")
    window: int | None = _key(None, doc="samples kept per QP window, windowed solvers only (default from the model's "
                                        "decay)")
    preview: int | None = _key(None, doc="samples of preview beyond the window, windowed solvers only (default from "
                                         "the model's decay)")


@dataclass(frozen=True)
class FeedforwardSpec:
    """``[feedforward]``: how the drive ``u_ff`` is designed (studio.feedforward)."""

    method: str = _key("auto", doc="'auto' or a method of studio.feedforward")
    reg: float = _key(1e-6, doc="dimensionless drive regularisation")
    reg_rate: float = _key(0.0, doc="dimensionless drive-rate regularisation")
    weights: tuple | None = _key(None, doc="per-output weights (default 1/var of each target channel)")
    limits: LimitsSpec | None = _key(None, doc="drive bounds {displacement, velocity, acceleration} (drive units, "
                                          "one number or one per input) and QP options {qp_solver, window, preview}")
    qp: QPOptions = field(default_factory=QPOptions)


@dataclass(frozen=True)
class SurfaceSpec:
    """``[controller.surface]``: a disk radius for the designed surface, or S given."""

    radius: float | str | None = _key(None, doc="disk radius for the movable sliding eigenvalues, or \"auto\" for the "
                                                "smallest attainable one")
    S: tuple | None = _key(None, doc="S given directly (m x p)")


@dataclass(frozen=True)
class ObserverSpec:
    """``[controller.observer]``: the gain L of the state-error observer (23)-(24)."""

    poles: str | tuple | None = _key(None, doc="'deadbeat' or a list of n-p poles")
    radius: float | None = _key(None, doc="spread real poles in [r/2, r]")
    L: tuple | None = _key(None, doc="gain given directly ((n-p) x m)")

    def options(self) -> dict:
        """Keyword options of ``studio.smc.observer_controller`` (``{}``: dead-beat)."""
        if self.L is not None:
            return {"L": self.L}
        if self.radius is not None:
            return {"radius": self.radius}
        if self.poles is not None:
            return {"poles": self.poles if isinstance(self.poles, str) else list(self.poles)}
        return {}


@dataclass(frozen=True)
class ControllerSpec:
    """``[controller]``: which laws, the reaching law Φ, the surface and the observer."""

    kinds: tuple = _key(CONTROLLER_KINDS, doc="controllers to design: any of 'smc', 'smc_de', 'smc_seo' "
                                              "(default all; [] = feed-forward only)")
    Phi: tuple | None = _key(None, doc="reaching law diagonal (17), one entry per input, 0 <= phi < 1 (default 0)")
    surface: SurfaceSpec | None = _key(None, doc="{radius = r} or {radius = \"auto\"} to design M, or {S = [[...]]} "
                                            "to give S (default: radius = \"auto\")")
    observer: ObserverSpec = _key(ObserverSpec(), doc="{poles = 'deadbeat'} (default), {radius = r} or {L = [[...]]}")
    estimator_leak: float = _key(1.0, doc="leak 0 < λ <= 1 of the disturbance estimator (21): d[k] = λ d[k-1] + ... "
                                         "(default 1, the paper's)")
    anti_windup: bool = _key(True, doc="feed the dynamic laws (22), (23)-(24) the drive actually applied when the "
                                       "actuator saturates (methods.md §9); without active limits the laws are the "
                                       "paper's exactly")
    design: str = _key("auto", doc="'auto' (default: with a parameter box and no surface, Phi, observer or leak "
                                   "given, the certified design of best worst case over the box; else as given), "
                                   "'certified' (always; the settings given are its reference), 'given' (these "
                                   "settings only)")

    @property
    def explicit(self) -> bool:
        """Whether the section sets the surface, Φ, the observer or the leak (the paper's hand-picked way)."""
        return (self.surface is not None or self.Phi is not None or self.observer != ObserverSpec()
                or self.estimator_leak != 1.0)


@dataclass(frozen=True)
class IdentificationSpec:
    """``[identification]``: options of ``[plant] identify`` (studio.identify)."""

    order: int | None = _key(None, doc="model order (default: gap rule on the singular values)")
    horizon: int | None = _key(None, doc="block rows of the Hankel matrices (default 30)")
    method: str = _key("moesp", doc="'moesp' (default) or 'n4sid'")
    feedthrough: str = _key("auto", doc="'auto' (default: D set to zero if negligible), 'estimate' or 'zero'")
    gap: float = _key(3.0, doc="singular-value ratio the gap rule counts as a gap")
    validate: Path | None = _key(None, doc="second CSV record for validation (default: hold out the end of the record)")
    validation_fraction: float = _key(0.25, doc="fraction held out when no validate file is given")
    remove_means: bool = _key(False, doc="subtract the record means first (sensor offsets)")
    blocking_zeros: tuple = _key((), doc="points z where H(z) = 0 is imposed, e.g. [1.0] for velocity/acceleration "
                                         "outputs")


@dataclass(frozen=True)
class NonlinearSpec:
    """``[verify.nonlinear]``: additive nonlinear plant terms (continuous time), as expressions."""

    state: Mapping = _key(None, doc="state = 'expr' added to the state derivative")
    output: Mapping = _key(None, doc="output = 'expr' added to the output")
    parameters: Mapping = _key(None, doc="name = value of the extra parameters the expressions use")


@dataclass(frozen=True)
class VerifyActuatorSpec:
    """``[verify.actuator]``: a servo in the verifier's rig that the design model does not have, or has with
    other values (studio.verify.rig_plant): "what if my actuator is slower than I think"."""

    f_act: float = _key(doc="bandwidth of the rig's servo in Hz (every drive)")
    zeta_act: float = _key(doc="damping ratio of the rig's servo")
    kind: str = _key("servo", doc="'servo': the second-order displacement servo of [plant] actuator")
    delay_samples: int = _key(0, doc="computation delay of the rig in samples (replaces [plant] delay_samples)")


@dataclass(frozen=True)
class VerifySpec:
    """``[verify]``: the verifier over the box and the rig effects it simulates (studio.verify, report.html)."""

    points: tuple = _key(("vertices", "random"), doc="points of the box besides model and system: any of 'vertices', "
                                                     "'grid', 'random'")
    samples: int = _key(200, doc="number of random points")
    grid: int = _key(3, doc="values per parameter of the grid")
    seed: int = _key(0, doc="seed of the random points and of the measurement noise")
    band: tuple | None = _key(None, doc="evaluation band [lo, hi] in Hz (default [0.5, 50], at most 0.8 x Nyquist)")
    noise: tuple | None = _key(None, doc="measurement noise std per output, in output units (default none)")
    u_min: tuple | None = _key(None, doc="actuator stroke limit per input, lower (default none)")
    u_max: tuple | None = _key(None, doc="actuator stroke limit per input, upper (default none)")
    rate_max: tuple | None = _key(None, doc="actuator velocity limit per input, drive units per second (default none)")
    nonlinear: NonlinearSpec | None = _key(None, doc="additive nonlinear plant terms: {state = {state = 'expr'}, "
                                                "output = {output = 'expr'}, parameters = {name = value}}")
    actuator: VerifyActuatorSpec | None = _key(None, doc="a servo in the rig the design model does not have (or "
                                                         "has with other values): {f_act, zeta_act, delay_samples}")

    @property
    def has_rig_effects(self) -> bool:
        """Noise, actuator limits or nonlinear terms are given."""
        return any(v is not None for v in (self.noise, self.u_min, self.u_max, self.rate_max, self.nonlinear,
                                           self.actuator))

    def as_dict(self) -> dict:
        return _plain(self)


@dataclass(frozen=True)
class BaselineSpec:
    """``[baseline]``: the drive-file iteration of the industrial tools (studio.twr), defaults of a rig engineer."""

    alpha: float = _key(0.7, doc="iteration gain, 0 < alpha <= 1")
    beta: float = _key(1e-3, doc="regularisation relative to the largest squared weighted gain in the band")
    coherence_min: float = _key(0.9, doc="coherence below which an output is not used at a frequency")
    band: tuple | None = _key(None, doc="iteration band [lo, hi] Hz (default: band_power of each target "
                                        "channel's power)")
    band_power: float = _key(0.9995, doc="fraction of each target channel's power the automatic band holds")
    iterations: int = _key(30, doc="updates after the initial drive")
    nperseg: int = _key(4096, doc="FRF segment length in samples")
    ident_seconds: float = _key(240.0, doc="length of the identification noise run in s")
    ident_seed: int = _key(0, doc="seed of the identification noise")
    ident_rms: float | None = _key(None, doc="RMS of the identification noise drive (default: RMS of the "
                                        "feed-forward drive)")

    def __post_init__(self):  # also built directly from Python (studio.twr): the ranges hold either way
        if not 0 < self.alpha <= 1:
            raise ProblemError(f"alpha must satisfy 0 < alpha <= 1 (iteration gain), got {self.alpha}")
        if not self.beta >= 0:
            raise ProblemError(f"beta must be >= 0, got {self.beta}")
        if not 0 <= self.coherence_min < 1:
            raise ProblemError(f"coherence_min must lie in [0, 1), got {self.coherence_min}")
        if not 0 < self.band_power <= 1:
            raise ProblemError(f"band_power must lie in (0, 1], got {self.band_power}")
        if int(self.iterations) < 0:
            raise ProblemError(f"iterations must be >= 0, got {self.iterations}")
        if self.band is not None:
            lo, hi = (float(b) for b in self.band)
            if not 0 <= lo < hi:
                raise ProblemError(f"band must be [lo, hi] Hz with 0 <= lo < hi, got {self.band}")
            object.__setattr__(self, "band", (lo, hi))


def _plain(x):
    """JSON-able copy of a section value."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return [_plain(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    return x


#: top-level sections of a problem file -> their documentation
SECTIONS = {
    "problem": "name and description",
    "plant": "the model: builder or matrices, outputs, sampling time (PlantSpec)",
    "parameters": "model, system, box and units of the parameters (ParameterSpec)",
    "target": "the target r (TargetSpec)",
    "feedforward": "the drive design (FeedforwardSpec)",
    "controller": "the sliding-mode laws (ControllerSpec)",
    "identification": "options of [plant] identify (IdentificationSpec)",
    "verify": "the verifier over the box and rig effects (VerifySpec)",
    "baseline": "the drive-file iteration baseline (BaselineSpec)",
}


@dataclass(frozen=True)
class Problem:
    """A validated problem (immutable): one typed value per section of the file.

    Attributes
    ----------
    name, description : str
    path : Path or None; file_hash : sha256 of the file bytes (provenance)
    plant, parameters, target, feedforward, controller, identification, verify, baseline : section values
    target is None when the file has no ``[target]`` (a target file must then be given to ``run``).
    """

    name: str
    description: str
    path: Path | None
    file_hash: str
    plant: PlantSpec
    parameters: ParameterSpec
    target: TargetSpec | None
    feedforward: FeedforwardSpec
    controller: ControllerSpec
    identification: IdentificationSpec
    verify: VerifySpec
    baseline: BaselineSpec

    # shorthands used throughout the orchestration layer
    @property
    def ts(self) -> float:
        return self.plant.ts

    @property
    def outputs(self) -> tuple:
        return self.plant.outputs

    @property
    def params_model(self) -> Mapping[str, float]:
        return self.parameters.model

    @property
    def params_system(self) -> Mapping[str, float]:
        return self.parameters.system

    @property
    def box(self) -> Mapping[str, tuple]:
        return self.parameters.box

    def resolve(self, relpath) -> Path:
        """A path in the problem file, relative to the file's folder."""
        base = self.path.parent if self.path is not None else Path.cwd()
        return (base / relpath).resolve()

    def as_dict(self) -> dict:
        """JSON-able view of every section (results.json provenance)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.name not in ("path", "file_hash")}


# ------------------------------------------------------------------------------------------ parsing


def _parse_plant(t, base) -> PlantSpec:
    _check_keys(t, section_keys(PlantSpec), "[plant]")
    for k in ("outputs", "ts"):
        if k not in t:
            raise ProblemError(f"[plant] is missing the required key {k!r} ({section_keys(PlantSpec)[k]})")
    outputs = _names(t["outputs"], "[plant].outputs")
    ts = _number(t["ts"], "[plant].ts", positive=True)
    has = [k for k in ("A", "B", "C") if k in t]
    if has and len(has) != 3:
        raise ProblemError("[plant] matrix form needs all of A, B and C")
    sources = (["builder"] if "builder" in t else []) + (["A"] if has else []) + (["discrete"] if "discrete" in t
                                                                                    else [])
    if len(sources) != 1:
        raise ProblemError(
            f"[plant] must give exactly one of ['builder', 'A', 'discrete'] (builder = 'quarter_car', the "
            f"continuous matrices A, B, C, or [plant.discrete] A, B, C, D); found {sources or 'none'}"
        )
    kw: dict = {"outputs": outputs, "ts": ts}
    if "builder" in t:
        kw["builder"] = _string(t["builder"], "[plant].builder")
    for k in ("A", "B", "C"):
        if k in t:
            kw[k] = _matrix(t[k], f"[plant].{k}")
            if max(len(kw[k]), max(len(r) for r in kw[k])) > MAX_STATES:
                raise ProblemError(f"[plant].{k} is {len(kw[k])} x {max(len(r) for r in kw[k])}; at most "
                                   f"{MAX_STATES} states, inputs or outputs are allowed")
    if "discrete" in t:
        d = _table(t["discrete"], "[plant.discrete]")
        _check_keys(d, {"A": 0, "B": 0, "C": 0, "D": 0}, "[plant.discrete]")
        miss = [k for k in "ABC" if k not in d]
        if miss:
            raise ProblemError(f"[plant.discrete] is missing {miss}; give A, B, C (and D, which must be zero)")
        kw["discrete"] = FrozenMap({k: _number_matrix(v, f"[plant.discrete].{k}") for k, v in d.items()})
    for k in ("states", "inputs"):
        if k in t:
            kw[k] = _names(t[k], f"[plant].{k}")
    for k in ("output_quantities", "output_units", "input_quantities", "input_units"):
        if k in t:
            v = t[k]
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise ProblemError(f"[plant].{k} must be a list of strings, got {v!r:.60}")
            kw[k] = tuple(v)
    if "output_quantities" in kw and len(kw["output_quantities"]) != len(outputs):
        raise ProblemError(f"[plant].output_quantities has {len(kw['output_quantities'])} entries, "
                           f"[plant].outputs names {len(outputs)}; give one per output")
    if "builder" in t:
        given = [k for k in ("output_quantities", "output_units", "input_quantities", "input_units") if k in t]
        if given:
            raise ProblemError(f"[plant] {given}: a builder declares the quantities and units of its signals; "
                               f"remove them (they are for plants given as matrices)")
    if "rank_tol" in t:
        kw["rank_tol"] = _number(t["rank_tol"], "[plant].rank_tol", positive=True)
    if "actuator" in t or "actuator_parameters" in t:
        kw["actuator"] = _string(t.get("actuator", "ideal"), "[plant].actuator", choices=ACTUATORS)
        if "builder" not in t and kw["actuator"] != "ideal":
            raise ProblemError("[plant].actuator is for builders; a plant given as matrices writes its actuator "
                               "states into A, B and C itself")
        if "actuator_parameters" in t:
            kw["actuator_parameters"] = _string(t["actuator_parameters"], "[plant].actuator_parameters",
                                                choices=("shared", "per_drive"))
            if kw["actuator"] == "ideal":
                raise ProblemError("[plant].actuator_parameters needs actuator = 'servo'; remove it or set the "
                                   "actuator")
    if "delay_samples" in t:
        kw["delay_samples"] = _integer(t["delay_samples"], "[plant].delay_samples", lo=0)
        if kw["delay_samples"] > 50:
            raise ProblemError(f"[plant].delay_samples = {kw['delay_samples']}: at most 50 samples of computation "
                               f"delay are modelled (each is a state of the sampled plant)")
    if "identify" in t:
        kw["identify"] = (base / _string(t["identify"], "[plant].identify")).resolve()
    return PlantSpec(**kw)


def _parse_parameters(t) -> ParameterSpec:
    _check_keys(t, section_keys(ParameterSpec), "[parameters]")
    if "model" not in t:
        raise ProblemError("[parameters] is missing the required table [parameters.model] (nominal values)")

    def values(tab, where):
        _table(tab, where)
        return {k: _number(v, f"{where}.{k}") for k, v in tab.items()}

    model = values(t["model"], "[parameters.model]")
    system = values(t.get("system", model), "[parameters.system]")
    if set(system) != set(model):
        raise ProblemError(
            f"[parameters.system] must name the same parameters as [parameters.model]: "
            f"missing {sorted(set(model) - set(system))}, extra {sorted(set(system) - set(model))}"
        )
    if "box" in t:
        box = {}
        for k, v in _table(t["box"], "[parameters.box]").items():
            if k not in model:
                raise ProblemError(f"[parameters.box].{k} is not a parameter; parameters: {sorted(model)}")
            if not (isinstance(v, list) and len(v) == 2):
                raise ProblemError(f"[parameters.box].{k} must be [lo, hi], got {v!r}")
            lo, hi = (_number(x, f"[parameters.box].{k}") for x in v)
            if not lo <= hi:
                raise ProblemError(f"[parameters.box].{k} = [{lo}, {hi}] has lo > hi")
            if not (lo <= model[k] <= hi):
                raise ProblemError(f"[parameters.box].{k} = [{lo}, {hi}] must contain the model value {model[k]}")
            if not (lo <= system[k] <= hi):
                raise ProblemError(f"[parameters.box].{k} = [{lo}, {hi}] must contain the system value {system[k]}: "
                                   f"the box is the spread of real specimens, the system among them")
            box[k] = (lo, hi)
    else:
        box = {k: (min(model[k], system[k]), max(model[k], system[k])) for k in model if model[k] != system[k]}
    units_table = _table(t.get("units", {}), "[parameters.units]")
    units = {k: _string(v, f"[parameters.units].{k}") for k, v in units_table.items()}
    return ParameterSpec(model=FrozenMap(model), system=FrozenMap(system),
                         box=FrozenMap(box), units=FrozenMap(units))


def _parse_target(t, base, ts) -> TargetSpec:
    _check_keys(t, section_keys(TargetSpec), "[target]")
    if "kind" not in t:
        raise ProblemError("[target] is missing the required key 'kind' ('iso8608' or 'file')")
    kind = _string(t["kind"], "[target].kind")
    if kind == "iso8608":
        miss = [k for k in ("road_class", "speed", "length", "seed") if k not in t]
        if miss:
            raise ProblemError(f"[target] kind = 'iso8608' needs {miss}")
        n_min = _number(t.get("n_min", 0.011), "[target].n_min", positive=True)
        n_max = _number(t.get("n_max", 2.83), "[target].n_max", positive=True)
        if not n_min < n_max:
            raise ProblemError(f"[target] needs n_min < n_max (spatial band, cycles/m), got {n_min} and {n_max}")
        geom: dict = {}
        for k in ("wheelbase", "track"):
            if k in t:
                geom[k] = _number(t[k], f"[target].{k}", positive=True)
        if "positions" in t:
            pos = t["positions"]
            if not isinstance(pos, list) or not pos or not all(isinstance(p, list) and len(p) == 2 for p in pos):
                raise ProblemError(f"[target].positions must be a list of [x, y] pairs in m, got {pos!r:.80}")
            geom["positions"] = tuple(tuple(_number(x, f"[target].positions[{i}]") for x in p)
                                      for i, p in enumerate(pos))
            if geom.keys() & {"wheelbase", "track"}:
                raise ProblemError("[target] give either positions or wheelbase/track, not both")
        length = _number(t["length"], "[target].length", positive=True)
        samples = length / ts
        if samples > MAX_SAMPLES:
            raise ProblemError(f"[target] length = {length:g} s at ts = {ts:g} s is {samples:.3g} samples; at most "
                               f"{MAX_SAMPLES:,} are allowed (10 h at 200 Hz): shorten the record or sample slower")
        return TargetSpec(
            **geom,
            kind="iso8608", road_class=_string(t["road_class"], "[target].road_class", choices=ROAD_CLASSES),
            speed=_number(t["speed"], "[target].speed", positive=True),
            length=length,
            seed=_integer(t["seed"], "[target].seed", lo=0),
            taper=_number(t.get("taper", 1.0), "[target].taper", nonneg=True), n_min=n_min, n_max=n_max,
        )
    if kind == "file":
        if "file" not in t:
            raise ProblemError("[target] kind = 'file' needs file = 'path/to/target.csv'")
        extra = [k for k in t if k not in ("kind", "file")]
        if extra:
            raise ProblemError(f"[target] kind = 'file' takes only 'file'; remove {extra}")
        return TargetSpec(kind="file", file=(base / _string(t["file"], "[target].file")).resolve())
    raise ProblemError(f"[target].kind must be 'iso8608' or 'file', got {kind!r}")


def _parse_feedforward(t) -> FeedforwardSpec:
    _check_keys(t, section_keys(FeedforwardSpec), "[feedforward]")
    kw: dict = {}
    if "method" in t:
        kw["method"] = _string(t["method"], "[feedforward].method")
    for k in ("reg", "reg_rate"):
        if k in t:
            kw[k] = _number(t[k], f"[feedforward].{k}", nonneg=True)
    if "weights" in t:
        kw["weights"] = _numbers(t["weights"], "[feedforward].weights", positive=True)
    if "limits" in t:
        lim = _table(t["limits"], "[feedforward.limits]")
        _check_keys(lim, section_keys(LimitsSpec) | section_keys(QPOptions), "[feedforward.limits]")
        bounds = {k: _numbers(lim[k], f"[feedforward.limits].{k}", positive=True, allow_inf=True)
                  for k in section_keys(LimitsSpec) if k in lim}
        qp: dict = {}
        if "qp_solver" in lim:
            qp["qp_solver"] = _string(lim["qp_solver"], "[feedforward.limits].qp_solver")
        if "window" in lim:
            qp["window"] = _integer(lim["window"], "[feedforward.limits].window", lo=1)
        if "preview" in lim:
            qp["preview"] = _integer(lim["preview"], "[feedforward.limits].preview", lo=0)
        kw["limits"] = LimitsSpec(**bounds) if bounds else None
        kw["qp"] = QPOptions(**qp)
    return FeedforwardSpec(**kw)


def _parse_controller(t) -> ControllerSpec:
    _check_keys(t, section_keys(ControllerSpec), "[controller]")
    kw: dict = {}
    if "kinds" in t:
        kinds = t["kinds"]
        if not isinstance(kinds, list) or not all(isinstance(k, str) for k in kinds):
            raise ProblemError(f"[controller].kinds must be a list of names, got {kinds!r:.60}")
        bad = [k for k in kinds if k not in CONTROLLER_KINDS]
        if bad:
            raise ProblemError(f"[controller].kinds has unknown controller(s) {bad}; choose from "
                               f"{list(CONTROLLER_KINDS)}")
        if len(set(kinds)) != len(kinds):
            raise ProblemError(f"[controller].kinds has repeated controllers: {kinds}")
        kw["kinds"] = tuple(kinds)
    kinds = kw.get("kinds", CONTROLLER_KINDS)
    if "Phi" in t:
        phi = _numbers(t["Phi"], "[controller].Phi")
        for i, ph in enumerate(phi):
            if not 0 <= ph < 1:
                raise ProblemError(f"[controller].Phi[{i}] = {ph}: reaching-law entries must satisfy 0 <= phi < 1")
        kw["Phi"] = phi
    if "surface" in t:
        s = _table(t["surface"], "[controller.surface]")
        _check_keys(s, section_keys(SurfaceSpec), "[controller.surface]")
        if ("radius" in s) == ("S" in s):
            raise ProblemError("[controller.surface] needs exactly one of radius = r or S = [[...]]")
        if "radius" in s:
            if s["radius"] == "auto":
                kw["surface"] = SurfaceSpec(radius="auto")
            else:
                r = _number(s["radius"], "[controller.surface].radius")
                if not 0 <= r < 1:
                    raise ProblemError(f"[controller.surface].radius must be in [0, 1) or \"auto\", got {r}")
                kw["surface"] = SurfaceSpec(radius=r)
        else:
            kw["surface"] = SurfaceSpec(S=_number_matrix(s["S"], "[controller.surface].S"))
    if "observer" in t:
        o = _table(t["observer"], "[controller.observer]")
        _check_keys(o, section_keys(ObserverSpec), "[controller.observer]")
        if len(o) > 1:
            raise ProblemError("[controller.observer] takes one of poles, radius or L")
        ob: dict = {}
        if "poles" in o:
            p = o["poles"]
            if isinstance(p, str):
                ob["poles"] = _string(p, "[controller.observer].poles", choices=("deadbeat",))
            else:
                ob["poles"] = _numbers(p, "[controller.observer].poles")
                bad = [x for x in ob["poles"] if not abs(x) < 1]
                if bad:
                    raise ProblemError(f"[controller.observer].poles {bad} lie outside the unit disk: the observer "
                                       f"error would grow; give poles with |z| < 1 (0 = dead-beat)")
        if "radius" in o:
            ob["radius"] = _number(o["radius"], "[controller.observer].radius")
            if not 0 <= ob["radius"] < 1:
                raise ProblemError(f"[controller.observer].radius must be in [0, 1), got {ob['radius']}")
        if "L" in o:
            ob["L"] = _number_matrix(o["L"], "[controller.observer].L")
        kw["observer"] = ObserverSpec(**ob)
    if "anti_windup" in t:
        kw["anti_windup"] = _bool(t["anti_windup"], "[controller].anti_windup")
    if "design" in t:
        kw["design"] = _string(t["design"], "[controller].design", choices=("auto", "certified", "given"))
    if "estimator_leak" in t:
        lk = _number(t["estimator_leak"], "[controller].estimator_leak")
        if not 0 < lk <= 1:
            raise ProblemError(f"[controller].estimator_leak = {lk}: it must satisfy 0 < leak <= 1 "
                               f"(1 = the paper's estimator)")
        kw["estimator_leak"] = lk
    return ControllerSpec(**kw)


def _parse_identification(t, base) -> IdentificationSpec:
    _check_keys(t, section_keys(IdentificationSpec), "[identification]")
    kw: dict = {}
    if "order" in t:
        kw["order"] = _integer(t["order"], "[identification].order", lo=1)
    if "horizon" in t:
        kw["horizon"] = _integer(t["horizon"], "[identification].horizon", lo=2)
    if "method" in t:
        kw["method"] = _string(t["method"], "[identification].method", choices=("moesp", "n4sid"))
    if "feedthrough" in t:
        kw["feedthrough"] = _string(t["feedthrough"], "[identification].feedthrough",
                                    choices=("auto", "estimate", "zero"))
    if "gap" in t:
        kw["gap"] = _number(t["gap"], "[identification].gap", lo=1.0, lo_open=True)
    if "validate" in t:
        kw["validate"] = (base / _string(t["validate"], "[identification].validate")).resolve()
    if "validation_fraction" in t:
        kw["validation_fraction"] = _number(t["validation_fraction"], "[identification].validation_fraction",
                                            lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    if "remove_means" in t:
        kw["remove_means"] = _bool(t["remove_means"], "[identification].remove_means")
    if "blocking_zeros" in t:
        kw["blocking_zeros"] = _numbers(t["blocking_zeros"], "[identification].blocking_zeros")
    return IdentificationSpec(**kw)


def _parse_verify(t) -> VerifySpec:
    _check_keys(t, section_keys(VerifySpec), "[verify]")
    kw: dict = {}
    if "points" in t:
        pts = t["points"]
        if not isinstance(pts, list) or not pts or any(p not in BOX_POINT_KINDS for p in pts):
            raise ProblemError(f"[verify].points has {pts!r:.60}; choose from {list(BOX_POINT_KINDS)}")
        kw["points"] = tuple(pts)
    if "samples" in t:
        kw["samples"] = _integer(t["samples"], "[verify].samples", lo=0)
    if "grid" in t:
        kw["grid"] = _integer(t["grid"], "[verify].grid", lo=2)
    if "seed" in t:
        kw["seed"] = _integer(t["seed"], "[verify].seed", lo=0)
    if "band" in t:
        kw["band"] = _band(t["band"], "[verify].band")
    if "noise" in t:
        kw["noise"] = _numbers(t["noise"], "[verify].noise", nonneg=True)
    for k in ("u_min", "u_max"):
        if k in t:
            kw[k] = _numbers(t[k], f"[verify].{k}")
    if "rate_max" in t:
        kw["rate_max"] = _numbers(t["rate_max"], "[verify].rate_max", positive=True)
    if "nonlinear" in t:
        nl = _table(t["nonlinear"], "[verify.nonlinear]")
        bad = [k for k in nl if k not in section_keys(NonlinearSpec)]
        if bad:
            raise ProblemError(f"unknown key(s) {bad} in [verify.nonlinear]; allowed: state, output, parameters")
        terms = {}
        for k in ("state", "output"):
            tab = _table(nl.get(k, {}), f"[verify.nonlinear].{k}")
            for n, e in tab.items():
                if isinstance(e, bool) or not isinstance(e, (str, int, float)):
                    raise ProblemError(f"[verify.nonlinear].{k}.{n} must be an expression string, got {e!r:.60}")
            terms[k] = FrozenMap(dict(tab))
        pars = _table(nl.get("parameters", {}), "[verify.nonlinear].parameters")
        terms["parameters"] = FrozenMap({n: _number(v, f"[verify.nonlinear].parameters.{n}")
                                                for n, v in pars.items()})
        kw["nonlinear"] = NonlinearSpec(**terms)
    if "actuator" in t:
        a = _table(t["actuator"], "[verify.actuator]")
        _check_keys(a, section_keys(VerifyActuatorSpec), "[verify.actuator]")
        miss = [k for k in ("f_act", "zeta_act") if k not in a]
        if miss:
            raise ProblemError(f"[verify.actuator] is missing {miss}: the rig's servo bandwidth f_act (Hz) and "
                               f"damping ratio zeta_act")
        ak: dict = {"kind": _string(a.get("kind", "servo"), "[verify.actuator].kind", choices=("servo",)),
                    "f_act": _number(a["f_act"], "[verify.actuator].f_act", positive=True),
                    "zeta_act": _number(a["zeta_act"], "[verify.actuator].zeta_act", positive=True)}
        if "delay_samples" in a:
            ak["delay_samples"] = _integer(a["delay_samples"], "[verify.actuator].delay_samples", lo=0)
            if ak["delay_samples"] > 50:
                raise ProblemError(f"[verify.actuator].delay_samples = {ak['delay_samples']}: at most 50 samples")
        kw["actuator"] = VerifyActuatorSpec(**ak)
    return VerifySpec(**kw)


def _parse_baseline(t) -> BaselineSpec:
    _check_keys(t, section_keys(BaselineSpec), "[baseline]")
    kw: dict = {}
    if "alpha" in t:
        kw["alpha"] = _number(t["alpha"], "[baseline].alpha", lo=0.0, hi=1.0, lo_open=True)
    if "beta" in t:
        kw["beta"] = _number(t["beta"], "[baseline].beta", nonneg=True)
    if "coherence_min" in t:
        kw["coherence_min"] = _number(t["coherence_min"], "[baseline].coherence_min", lo=0.0, hi=1.0, hi_open=True)
    if "band" in t:
        kw["band"] = _band(t["band"], "[baseline].band")
    if "band_power" in t:
        kw["band_power"] = _number(t["band_power"], "[baseline].band_power", lo=0.0, hi=1.0, lo_open=True)
    if "iterations" in t:
        kw["iterations"] = _integer(t["iterations"], "[baseline].iterations", lo=0)
    if "nperseg" in t:
        kw["nperseg"] = _integer(t["nperseg"], "[baseline].nperseg", lo=16)
    if "ident_seconds" in t:
        kw["ident_seconds"] = _number(t["ident_seconds"], "[baseline].ident_seconds", positive=True)
    if "ident_seed" in t:
        kw["ident_seed"] = _integer(t["ident_seed"], "[baseline].ident_seed", lo=0)
    if "ident_rms" in t:
        kw["ident_rms"] = _number(t["ident_rms"], "[baseline].ident_rms", positive=True)
    return BaselineSpec(**kw)


def parse_problem(data: Mapping, *, path: Path | None = None, file_hash: str = "") -> Problem:
    """Validate the parsed TOML ``data`` and build a :class:`Problem` (relative paths resolve against
    ``path``'s folder, or the working directory without a path)."""
    _check_keys(data, SECTIONS, "the problem file (top-level sections)")
    for sec in ("problem", "plant"):
        if sec not in data:
            raise ProblemError(f"missing section [{sec}] ({SECTIONS[sec]})")
    discrete = isinstance(data["plant"], dict) and "discrete" in data["plant"]
    if "parameters" not in data and not discrete:
        raise ProblemError(f"missing section [parameters] ({SECTIONS['parameters']})")
    for sec in data:
        _table(data[sec], f"[{sec}]")
    base = path.parent if path is not None else Path.cwd()
    prob = data["problem"]
    _check_keys(prob, {"name": 0, "description": 0}, "[problem]")
    if "name" not in prob:
        raise ProblemError("[problem] is missing the required key 'name' (identifier used in reports)")
    name = _string(prob["name"], "[problem].name")
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}", name) or ".." in name:
        raise ProblemError(f"[problem].name = {name!r} must be an identifier of letters, digits, '_', '-' and '.' "
                           f"(it names the output folder out/<name>), e.g. 'quarter_car_paper'")
    plant = _parse_plant(data["plant"], base)
    baseline = _parse_baseline(data.get("baseline", {}))
    if baseline.ident_seconds / plant.ts > MAX_SAMPLES:
        raise ProblemError(f"[baseline] ident_seconds = {baseline.ident_seconds:g} s at ts = {plant.ts:g} s is "
                           f"{baseline.ident_seconds / plant.ts:.3g} samples; at most {MAX_SAMPLES:,} are allowed")
    return Problem(
        name=name,
        description=_string(prob.get("description", ""), "[problem].description"),
        path=path,
        file_hash=file_hash,
        plant=plant,
        parameters=(_parse_parameters(data["parameters"]) if "parameters" in data else
                    ParameterSpec(model=FrozenMap(), system=FrozenMap(), box=FrozenMap(), units=FrozenMap())),
        target=_parse_target(data["target"], base, plant.ts) if "target" in data else None,
        feedforward=_parse_feedforward(data.get("feedforward", {})),
        controller=_parse_controller(data.get("controller", {})),
        identification=_parse_identification(data.get("identification", {}), base),
        verify=_parse_verify(data.get("verify", {})),
        baseline=baseline,
    )


def load_problem(path) -> Problem:
    """Read and validate a problem file (see ``problems/README.md``)."""
    path = Path(path)
    if not path.is_file():
        raise ProblemError(f"problem file {str(path)!r} does not exist or is not a file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ProblemError(f"problem file {str(path)!r} cannot be read: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ProblemError(f"{path.name} is not valid TOML: {exc}") from None
    return parse_problem(data, path=path.resolve(), file_hash=hashlib.sha256(raw).hexdigest())
