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
from typing import Any, ClassVar, Literal, get_args

from .errors import ProblemError
from .files import MIB, read_bytes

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
    "AcceptanceSpec",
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


#: largest number of points of the box the verifier simulates at once (vertices + grid + random + 2)
MAX_BOX_POINTS = 20_000
#: the verifier's work arrays, estimated before the design (points x samples x (outputs + 1) x 4 arrays x 8 bytes)
MAX_VERIFY_BYTES = 4 << 30
#: largest magnitude of a physical parameter value, in SI units
MAX_MAGNITUDE = 1e12
#: largest seed (numpy takes any, a seed above 2**63 - 1 is no longer a number anybody typed)
MAX_SEED = 2**63 - 1
#: largest regularisation weight (dimensionless; 1 already weighs the drive as much as the tracking error, and
#: at 1e3 the paper problem's drive is so small that the feed-forward VAF reads -1.3e9 %)
MAX_REG = 1.0
#: largest measurement-noise standard deviation, in output units
MAX_NOISE = 1e6


@dataclass(frozen=True)
class Bound:
    """The allowed range of a numeric key (each entry of a list, each value of a table): finite, and
    ``lo <(=) x <(=) hi``. Checked when a section value is made (``__post_init__``), so a value built by
    :func:`dataclasses.replace` (``studio.sweep``) is checked by the same rule as the file's."""

    lo: float | None = None
    hi: float | None = None
    finite: bool = True
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    integer: bool = False
    why: str = ""

    def text(self, name: str) -> str:
        s = name
        if self.lo is not None:
            s = f"{_show(self.lo)} {'<' if self.lo_open else '<='} {s}"
        if self.hi is not None:
            s = f"{s} {'<' if self.hi_open else '<='} {_show(self.hi)}"
        return s + (f" {self.unit}" if self.unit else "")

    def holds(self, x: float) -> bool:
        if self.lo is not None and (x < self.lo or (self.lo_open and x == self.lo)):
            return False
        return not (self.hi is not None and (x > self.hi or (self.hi_open and x == self.hi)))


def _show(v) -> str:
    """A value for a message: a huge integer by its number of digits, not its 400 digits."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**30:
        return f"an integer of {len(str(abs(v)))} digits" if v.bit_length() < 14000 else "an integer of > 4000 digits"
    if isinstance(v, float) and abs(v) >= 1e6:
        return f"{v:g}"
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**4:
        return f"{v:,}"
    return repr(v)


def _check_bound(v, where: str, name: str, bound: Bound) -> None:
    if isinstance(v, (tuple, list)):
        for i, x in enumerate(v):
            _check_bound(x, f"{where}[{i}]", name, bound)
        return
    if isinstance(v, Mapping):
        for k, x in v.items():
            _check_bound(x, f"{where}.{k}", name, bound)
        return
    if v is None or isinstance(v, str):  # absent, or a word ("auto", "deadbeat") checked by the parser
        return
    if not bound.finite and isinstance(v, float) and v == math.inf:  # "no bound"
        return
    allowed = bound.text(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProblemError(f"{where} must be a number ({allowed}), got {_show(v)}")
    if bound.integer and not isinstance(v, int):
        raise ProblemError(f"{where} must be an integer ({allowed}), got {_show(v)}")
    if isinstance(v, int) and v.bit_length() > 1000:
        raise ProblemError(f"{where} is out of range: allowed {allowed}; got {_show(v)}")
    if not math.isfinite(float(v)):
        raise ProblemError(f"{where} is out of range: allowed {allowed}, a finite number; got {_show(v)}")
    if not bound.holds(v):
        raise ProblemError(f"{where} is out of range: allowed {allowed}; got {_show(v)}"
                           + (f" ({bound.why})" if bound.why else ""))


class _Checked:
    """Mixin of the section dataclasses: every key with a :class:`Bound` is checked on construction."""

    SECTION: ClassVar[str] = ""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            bound, choices = f.metadata.get("bound"), f.metadata.get("choices")
            name = f.metadata.get("toml") or f.name
            value = getattr(self, f.name)
            if bound is not None and isinstance(value, Mapping):  # a table of values: [parameters.model].m_c
                for k, x in value.items():
                    _check_bound(x, f"{self.SECTION[:-1]}.{name}].{k}", k, bound)
            elif bound is not None:
                _check_bound(value, f"{self.SECTION}.{name}", name, bound)
            if choices is not None and value is not None:
                for v in value if isinstance(value, tuple) else (value,):
                    if v not in choices:
                        raise ProblemError(f"{self.SECTION}.{name} = {v!r:.40} is not allowed; choose from "
                                           f"{list(choices)}")


def _key(default: Any = dataclasses.MISSING, *, doc: str, toml: str | None = None, bound: Bound | None = None,
         choices: tuple | None = None):
    """A field that is a key of the problem file: its default, its documentation and its allowed range or
    words, in one place."""
    meta = {"doc": doc, "toml": toml, "bound": bound, "choices": choices}
    if isinstance(default, (list, dict, set)):
        raise TypeError("problem keys must have immutable defaults")  # programming error, not user input
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def section_keys(cls: type) -> dict[str, str]:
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
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProblemError(f"{where} must be a finite number, got {v!r:.60}")
    if isinstance(v, int) and abs(v) > MAX_MAGNITUDE**2:  # beyond any physical value, and float(v) may overflow
        raise ProblemError(f"{where} must be a finite number of plausible magnitude (|x| <= {MAX_MAGNITUDE:g}), got "
                           f"{_show(v)}")
    if not math.isfinite(float(v)):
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
        raise ProblemError(f"{where} must be an integer, got {_show(v) if isinstance(v, float) else repr(v)[:60]}")
    if lo is not None and v < lo:
        raise ProblemError(f"{where} = {_show(v)} must be >= {lo}")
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
    lo, hi = _numbers(v, where, length=2)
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
            if not isinstance(x, str):
                _number(x, f"{where}[{i}][{j}]")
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
class PlantSpec(_Checked):
    """``[plant]``: where the model comes from and what is measured."""

    SECTION: ClassVar[str] = "[plant]"

    outputs: tuple = _key(doc="output names, one per measured channel (p >= m)")
    ts: float = _key(doc="sampling time in seconds (exact zero-order hold)", bound=Bound(0, 1, lo_open=True, unit="s"))
    builder: str | None = _key(None, doc="name of a built-in model, e.g. 'quarter_car' (or give A, B, C)")
    states: tuple | None = _key(None, doc="state names (matrix form)")
    inputs: tuple | None = _key(None, doc="input names (matrix form; record columns of the drives with identify)")
    A: tuple | None = _key(None, doc="continuous-time A: rows of numbers or expressions of the parameters",
                           bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    B: tuple | None = _key(None, doc="continuous-time B", bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    C: tuple | None = _key(None, doc="output matrix C (y = C x)", bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    discrete: Mapping | None = _key(None, doc="the plant as discrete-time matrices {A, B, C, D} at ts (what `studio "
                                              "identify` writes), instead of a builder or A, B, C",
                                  bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    output_quantities: tuple | None = _key(None, doc="physical quantity of each output (matrix form; a builder "
                                                 "declares its own): displacement, velocity, acceleration, angle, "
                                                 "angular_velocity, angular_acceleration, force or other")
    output_units: tuple | None = _key(None, doc="unit of each output (default: the SI unit of its quantity)")
    input_quantities: tuple | None = _key(None, doc="physical quantity of each input (matrix form)")
    input_units: tuple | None = _key(None, doc="unit of each input (default: the SI unit of its quantity)")
    rank_tol: float | None = _key(None, doc="absolute tolerance of rank decisions (zeros, canonical form)",
                                  bound=Bound(0, 1, lo_open=True))
    actuator: str = _key("ideal", doc="actuator in front of each drive of a builder: 'ideal' (the drive is the base "
                                      "displacement) or 'servo' (second-order displacement servo, parameters "
                                      "f_act in Hz and zeta_act)")
    actuator_parameters: str = _key("shared", doc="'shared' (one pair f_act, zeta_act for all drives) or "
                                                  "'per_drive' (f_act_<drive>, zeta_act_<drive>, e.g. f_act_fl)")
    delay_samples: int = _key(0, doc="computation delay: the controller's output is applied this many samples late "
                                     "(k extra states of the sampled plant)",
                              bound=Bound(0, 50, integer=True))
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
class ParameterSpec(_Checked):
    """``[parameters]``: nominal (design) values, the true specimen, the uncertainty box, units."""

    SECTION: ClassVar[str] = "[parameters]"

    model: Mapping = _key(doc="nominal parameter values the design uses", bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    system: Mapping = _key(None, doc="true parameter values the verifier simulates (default: model)",
                           bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    box: Mapping = _key(None, doc="name = [lo, hi] per uncertain parameter (default: spanned by model and system)",
                        bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    units: Mapping = _key(None, doc="name = unit string, for reports")


@dataclass(frozen=True)
class TargetSpec(_Checked):
    """``[target]``: a synthetic ISO 8608 road driven through the system, or a measured file."""

    SECTION: ClassVar[str] = "[target]"

    kind: Literal["iso8608", "file"] = _key(doc="'iso8608' (synthetic road through the system) or 'file' (CSV)")
    road_class: str | None = _key(None, doc="ISO 8608 class A..H", choices=ROAD_CLASSES)
    speed: float | None = _key(None, doc="vehicle speed, m/s", bound=Bound(0, 150, lo_open=True, unit="m/s"))
    length: float | None = _key(None, doc="record length, s", bound=Bound(0, None, lo_open=True, unit="s"))
    seed: int | None = _key(None, doc="random seed of the road phases", bound=Bound(0, MAX_SEED, integer=True))
    taper: float = _key(1.0, doc="fade in/out at both ends, s", bound=Bound(0, 3600, unit="s"))
    n_min: float = _key(0.011, doc="lowest spatial frequency, cycles/m",
                        bound=Bound(0, 100, lo_open=True, unit="cycles/m"))
    n_max: float = _key(2.83, doc="highest spatial frequency, cycles/m",
                        bound=Bound(0, 100, lo_open=True, unit="cycles/m"))
    file: Path | None = _key(None, doc="CSV target, path relative to the problem file (kind = 'file')")
    wheelbase: float | None = _key(None, doc="distance from the front to the rear axle, m (multi-post rigs; default: "
                                             "the builder's a_f + a_r)", bound=Bound(0, 100, lo_open=True, unit="m"))
    track: float | None = _key(None, doc="distance between the left and right wheels, m (four-poster; default: "
                                         "the builder's 2 t_f)", bound=Bound(0, 100, lo_open=True, unit="m"))
    positions: tuple | None = _key(None, doc="road contact point of each drive, [[x, y], ...] in m: x behind the "
                                             "front axle, y to the left (default: from the builder's geometry)",
                                    bound=Bound(-1000, 1000, unit="m"))


@dataclass(frozen=True)
class LimitsSpec(_Checked):
    """The drive bounds of ``[feedforward.limits]`` (drive units; one number or one per input)."""

    SECTION: ClassVar[str] = "[feedforward.limits]"

    displacement: tuple | None = _key(None, doc="|u| bound", bound=Bound(0, None, finite=False, lo_open=True))
    velocity: tuple | None = _key(None, doc="|du/dt| bound", bound=Bound(0, None, finite=False, lo_open=True))
    acceleration: tuple | None = _key(None, doc="|d2u/dt2| bound", bound=Bound(0, None, finite=False, lo_open=True))

    def as_mapping(self) -> dict:
        """``{kind: bounds}`` of the bounds given (``studio.feedforward.normalize_limits``)."""
        return {k: list(v) for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True)
class QPOptions(_Checked):
    """The QP options written in ``[feedforward.limits]`` beside the bounds."""

    SECTION: ClassVar[str] = "[feedforward.limits]"

    qp_solver: str = _key("riccati_ipm", doc="riccati_ipm (default: interior point over the whole horizon, one "
                                             "Riccati recursion per iteration), or osqp, proxqp, qrqp (windowed QP)")
    window: int | None = _key(None, doc="samples kept per QP window, windowed solvers only (default from the model's "
                                        "decay)", bound=Bound(1, MAX_SAMPLES, integer=True))
    preview: int | None = _key(None, doc="samples of preview beyond the window, windowed solvers only (default from "
                                         "the model's decay)", bound=Bound(0, MAX_SAMPLES, integer=True))


@dataclass(frozen=True)
class FeedforwardSpec(_Checked):
    """``[feedforward]``: how the drive ``u_ff`` is designed (studio.feedforward)."""

    SECTION: ClassVar[str] = "[feedforward]"

    method: str = _key("auto", doc="'auto' or a method of studio.feedforward")
    reg: float = _key(1e-6, doc="dimensionless drive regularisation", bound=Bound(0, MAX_REG))
    reg_rate: float = _key(0.0, doc="dimensionless drive-rate regularisation", bound=Bound(0, MAX_REG))
    weights: tuple | None = _key(None, doc="per-output weights (default 1/var of each target channel)",
                                 bound=Bound(0, MAX_MAGNITUDE, lo_open=True))
    limits: LimitsSpec | None = _key(None, doc="drive bounds {displacement, velocity, acceleration} (drive units, "
                                          "one number or one per input) and QP options {qp_solver, window, preview}")
    qp: QPOptions = field(default_factory=QPOptions)


@dataclass(frozen=True)
class SurfaceSpec(_Checked):
    """``[controller.surface]``: a disk radius for the designed surface, or S given."""

    SECTION: ClassVar[str] = "[controller.surface]"

    radius: float | str | None = _key(None, doc="disk radius for the movable sliding eigenvalues, or \"auto\" for the "
                                                "smallest attainable one", bound=Bound(0, 1, hi_open=True))
    S: tuple | None = _key(None, doc="S given directly (m x p)", bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))


@dataclass(frozen=True)
class ObserverSpec(_Checked):
    """``[controller.observer]``: the gain L of the state-error observer (23)-(24)."""

    SECTION: ClassVar[str] = "[controller.observer]"

    poles: str | tuple | None = _key(None, doc="'deadbeat' or a list of n-p poles",
                                     bound=Bound(-1, 1, lo_open=True, hi_open=True,
                                                 why="a pole outside the unit disk lets the observer error grow; "
                                                     "0 = dead-beat"))
    radius: float | None = _key(None, doc="spread real poles in [r/2, r]", bound=Bound(0, 1, hi_open=True))
    L: tuple | None = _key(None, doc="gain given directly ((n-p) x m)", bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))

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
class ControllerSpec(_Checked):
    """``[controller]``: which laws, the reaching law Φ, the surface and the observer."""

    SECTION: ClassVar[str] = "[controller]"

    kinds: tuple = _key(CONTROLLER_KINDS, doc="controllers to design: any of 'smc', 'smc_de', 'smc_seo' "
                                              "(default all; [] = feed-forward only)")
    Phi: tuple | None = _key(None, doc="reaching law diagonal (17), one entry per input, 0 <= phi < 1 (default 0)",
                             bound=Bound(0, 1, hi_open=True))
    surface: SurfaceSpec | None = _key(None, doc="{radius = r} or {radius = \"auto\"} to design M, or {S = [[...]]} "
                                            "to give S (default: radius = \"auto\")")
    observer: ObserverSpec = _key(ObserverSpec(), doc="{poles = 'deadbeat'} (default), {radius = r} or {L = [[...]]}")
    estimator_leak: float = _key(1.0, doc="leak 0 < λ <= 1 of the disturbance estimator (21): d[k] = λ d[k-1] + ... "
                                         "(default 1, the paper's)", bound=Bound(0, 1, lo_open=True))
    anti_windup: bool = _key(True, doc="feed the dynamic laws (22), (23)-(24) the drive actually applied when the "
                                       "actuator saturates (docs/methods.md §9); without active limits the laws are "
                                       "the paper's exactly")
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
class IdentificationSpec(_Checked):
    """``[identification]``: options of ``[plant] identify`` (studio.identify)."""

    SECTION: ClassVar[str] = "[identification]"

    order: int | None = _key(None, doc="model order (default: gap rule on the singular values)",
                              bound=Bound(1, MAX_STATES, integer=True))
    horizon: int | None = _key(None, doc="block rows of the Hankel matrices (default 30)",
                                bound=Bound(2, 10_000, integer=True))
    method: str = _key("moesp", doc="'moesp' (default) or 'n4sid'")
    feedthrough: str = _key("auto", doc="'auto' (default: D set to zero if negligible), 'estimate' or 'zero'")
    gap: float = _key(3.0, doc="singular-value ratio the gap rule counts as a gap", bound=Bound(1, 1e12, lo_open=True))
    validate: Path | None = _key(None, doc="second CSV record for validation (default: hold out the end of the record)")
    validation_fraction: float = _key(0.25, doc="fraction held out when no validate file is given",
                                     bound=Bound(0, 1, lo_open=True, hi_open=True))
    remove_means: bool = _key(False, doc="subtract the record means first (sensor offsets)")
    blocking_zeros: tuple = _key((), doc="points z where H(z) = 0 is imposed, e.g. [1.0] for velocity/acceleration "
                                         "outputs", bound=Bound(-1e6, 1e6))


@dataclass(frozen=True)
class NonlinearSpec(_Checked):
    """``[verify.nonlinear]``: additive nonlinear plant terms (continuous time), as expressions."""

    SECTION: ClassVar[str] = "[verify.nonlinear]"

    state: Mapping = _key(None, doc="state = 'expr' added to the state derivative")
    output: Mapping = _key(None, doc="output = 'expr' added to the output")
    parameters: Mapping = _key(None, doc="name = value of the extra parameters the expressions use",
                               bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))


@dataclass(frozen=True)
class VerifyActuatorSpec(_Checked):
    """``[verify.actuator]``: a servo in the verifier's rig that the design model does not have, or has with
    other values (studio.verify.rig_plant): "what if my actuator is slower than I think"."""

    SECTION: ClassVar[str] = "[verify.actuator]"

    f_act: float = _key(doc="bandwidth of the rig's servo in Hz (every drive)",
                        bound=Bound(0, 1e5, lo_open=True, unit="Hz"))
    zeta_act: float = _key(doc="damping ratio of the rig's servo", bound=Bound(0, 100, lo_open=True))
    kind: str = _key("servo", doc="'servo': the second-order displacement servo of [plant] actuator")
    delay_samples: int = _key(0, doc="computation delay of the rig in samples (replaces [plant] delay_samples)",
                             bound=Bound(0, 50, integer=True))


@dataclass(frozen=True)
class VerifySpec(_Checked):
    """``[verify]``: the verifier over the box and the rig effects it simulates (studio.verify, report.html)."""

    SECTION: ClassVar[str] = "[verify]"

    points: tuple = _key(("vertices", "random"), doc="points of the box besides model and system: any of 'vertices', "
                                                     "'grid', 'random'", choices=BOX_POINT_KINDS)
    samples: int = _key(200, doc="number of random points", bound=Bound(0, MAX_BOX_POINTS, integer=True))
    grid: int = _key(3, doc="values per parameter of the grid", bound=Bound(2, MAX_BOX_POINTS, integer=True))
    seed: int = _key(0, doc="seed of the random points and of the measurement noise",
                     bound=Bound(0, MAX_SEED, integer=True))
    band: tuple | None = _key(None, doc="evaluation band [lo, hi] in Hz (default [0.5, 50], at most 0.8 x Nyquist)",
                              bound=Bound(0, 1e6, unit="Hz"))
    noise: tuple | None = _key(None, doc="measurement noise std per output, in output units (default none)",
                               bound=Bound(0, MAX_NOISE))
    u_min: tuple | None = _key(None, doc="actuator stroke limit per input, lower (default none)",
                               bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    u_max: tuple | None = _key(None, doc="actuator stroke limit per input, upper (default none)",
                               bound=Bound(-MAX_MAGNITUDE, MAX_MAGNITUDE))
    rate_max: tuple | None = _key(None, doc="actuator velocity limit per input, drive units per second (default none)",
                                  bound=Bound(0, MAX_MAGNITUDE, lo_open=True))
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
class BaselineSpec(_Checked):
    """``[baseline]``: the drive-file iteration of the industrial tools (studio.twr), defaults of a rig engineer."""

    SECTION: ClassVar[str] = "[baseline]"

    alpha: float = _key(0.7, doc="iteration gain, 0 < alpha <= 1", bound=Bound(0, 1, lo_open=True))
    beta: float = _key(1e-3, doc="regularisation relative to the largest squared weighted gain in the band",
                       bound=Bound(0, MAX_REG))
    coherence_min: float = _key(0.9, doc="coherence below which an output is not used at a frequency",
                                bound=Bound(0, 1, hi_open=True))
    band: tuple | None = _key(None, doc="iteration band [lo, hi] Hz (default: band_power of each target "
                                        "channel's power)", bound=Bound(0, 1e6, unit="Hz"))
    band_power: float = _key(0.9995, doc="fraction of each target channel's power the automatic band holds",
                             bound=Bound(0, 1, lo_open=True))
    iterations: int = _key(30, doc="updates after the initial drive", bound=Bound(0, 10_000, integer=True))
    nperseg: int = _key(4096, doc="FRF segment length in samples", bound=Bound(16, MAX_SAMPLES, integer=True))
    ident_seconds: float = _key(240.0, doc="length of the identification noise run in s",
                                bound=Bound(0, None, lo_open=True, unit="s"))
    ident_seed: int = _key(0, doc="seed of the identification noise", bound=Bound(0, MAX_SEED, integer=True))
    ident_rms: float | None = _key(None, doc="RMS of the identification noise drive (default: RMS of the "
                                        "feed-forward drive)", bound=Bound(0, MAX_MAGNITUDE, lo_open=True))

    def __post_init__(self):  # also built directly from Python (studio.twr): the ranges hold either way
        super().__post_init__()
        if self.band is not None:
            lo, hi = (float(b) for b in self.band)
            if not 0 <= lo < hi:
                raise ProblemError(f"band must be [lo, hi] Hz with 0 <= lo < hi, got {self.band}")
            object.__setattr__(self, "band", (lo, hi))


@dataclass(frozen=True)
class AcceptanceSpec(_Checked):
    """``[acceptance]``: the criteria a measured (or predicted) response is accepted by, per output
    (studio.acceptance; ``studio assess``, ``studio iterate``)."""

    SECTION: ClassVar[str] = "[acceptance]"

    vaf_min: float = _key(99.0, doc="lowest VAF per output, percent", bound=Bound(-1e6, 100, unit="%"))
    rms_error_max: float = _key(0.1, doc="largest RMS of the error relative to the target's RMS",
                                bound=Bound(0, 1e3, lo_open=True))
    band: tuple | None = _key(None, doc="evaluation band [lo, hi] Hz of the PSD criterion (default: [verify].band, "
                                        "else [0.5, 50] cut at 0.8 x Nyquist)", bound=Bound(0, 1e6, unit="Hz"))
    psd_tolerance_db: float = _key(3.0, doc="largest |10 log10(PSD response / PSD target)| in any one-third-octave "
                                            "band of the evaluation band, dB (MIL-STD-810H 525.2: +-3 dB)",
                                   bound=Bound(0, 100, lo_open=True, unit="dB"))
    psd_floor_db: float = _key(-40.0, doc="one-third-octave bands whose target power lies more than this below the "
                                          "strongest band are not judged, dB", bound=Bound(-300, 0, unit="dB"))
    window: float = _key(0.5, doc="length of the running RMS window of the windowed error, s",
                         bound=Bound(0, 3600, lo_open=True, unit="s"))
    window_error_max: float = _key(0.2, doc="largest running RMS of the error (window above) relative to the "
                                            "target's RMS", bound=Bound(0, 1e3, lo_open=True))
    basquin_exponent: float = _key(5.0, doc="Basquin exponent k of the pseudo-damage sum(n_i S_i^k) of the "
                                            "rainflow cycles (ASTM E1049-85)", bound=Bound(1, 20))
    damage_ratio: tuple = _key((0.8, 1.25), doc="[lo, hi] accepted ratio of the response's pseudo-damage to the "
                                                "target's", bound=Bound(0, 1e6, lo_open=True))

    def __post_init__(self):
        super().__post_init__()
        lo, hi = (float(x) for x in self.damage_ratio)
        if not 0 < lo <= 1 <= hi:
            raise ProblemError(f"[acceptance].damage_ratio = {list(self.damage_ratio)} must be [lo, hi] with "
                               f"0 < lo <= 1 <= hi")
        object.__setattr__(self, "damage_ratio", (lo, hi))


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
    "acceptance": "the acceptance criteria of a measured response (AcceptanceSpec)",
}


@dataclass(frozen=True)
class Problem:
    """A validated problem (immutable): one typed value per section of the file.

    Attributes
    ----------
    name, description : str
    path : Path or None; file_hash : sha256 of the file bytes (provenance)
    plant, parameters, target, feedforward, controller, identification, verify, baseline, acceptance : section
    values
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
    acceptance: AcceptanceSpec = field(default_factory=AcceptanceSpec)

    def __post_init__(self):
        """The checks across sections (a problem made by :func:`dataclasses.replace` is checked the same way):
        record lengths against :data:`MAX_SAMPLES`, the verifier's points and memory against
        :data:`MAX_BOX_POINTS` and :data:`MAX_VERIFY_BYTES`, before anything is designed or allocated."""
        ts = self.plant.ts
        tgt = self.target
        n = 0
        if tgt is not None and tgt.kind == "iso8608" and tgt.length is not None:
            n = tgt.length / ts
            if n > MAX_SAMPLES:
                raise ProblemError(f"[target] length = {_show(tgt.length)} s at ts = {ts:g} s is {n:.3g} samples; at "
                                   f"most {MAX_SAMPLES:,} are allowed (10 h at 200 Hz): shorten the record or sample "
                                   f"slower")
        ident = self.baseline.ident_seconds / ts
        if ident > MAX_SAMPLES:
            raise ProblemError(f"[baseline] ident_seconds = {_show(self.baseline.ident_seconds)} s at ts = {ts:g} s is "
                               f"{ident:.3g} samples; at most {MAX_SAMPLES:,} are allowed")
        points = self.box_points_count()
        if points > MAX_BOX_POINTS:
            raise ProblemError(f"[verify] points = {list(self.verify.points)} give {_show(points)} points of the box "
                               f"({len(self.box)} parameters; samples = {_show(self.verify.samples)}, grid = "
                               f"{_show(self.verify.grid)}); at most {MAX_BOX_POINTS:,} are simulated: lower samples "
                               f"or grid, or drop 'grid'")
        need = points * n * (len(self.plant.outputs) + 1) * 4 * 8
        if need > MAX_VERIFY_BYTES:
            raise ProblemError(f"[verify] {points:,} points of the box x {int(n):,} samples need about "
                               f"{need / 2**30:.1f} GiB of work arrays; at most {MAX_VERIFY_BYTES / 2**30:.0f} GiB are "
                               f"allowed: fewer points (samples, grid) or a shorter target")

    def box_points_count(self) -> int:
        """How many points the verifier simulates: the model, the system and the requested points of the box."""
        d = len(self.parameters.box or ())
        count = 2
        for kind in self.verify.points:
            if kind == "vertices":
                count += 2**d if d < 64 else MAX_BOX_POINTS + 1
            elif kind == "grid":
                count += self.verify.grid**d if d * math.log2(max(self.verify.grid, 2)) < 64 else MAX_BOX_POINTS + 1
            elif kind == "random":
                count += self.verify.samples
        return count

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

    @property
    def input_files(self) -> tuple:
        """``(what, path)`` of every file this problem reads: the problem file, a measured target, the record a
        model is identified from, its validation record (an output folder may never hold one of them)."""
        files = [("the problem file", self.path),
                 ("the target file", self.target.file if self.target is not None else None),
                 ("the identification record", self.plant.identify),
                 ("the validation record", self.identification.validate)]
        return tuple((what, path) for what, path in files if path is not None)

    def resolve(self, relpath: str | Path) -> Path:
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
    ts = _number(t["ts"], "[plant].ts")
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
        kw["rank_tol"] = _number(t["rank_tol"], "[plant].rank_tol")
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


def _parse_target(t, base) -> TargetSpec:
    _check_keys(t, section_keys(TargetSpec), "[target]")
    if "kind" not in t:
        raise ProblemError("[target] is missing the required key 'kind' ('iso8608' or 'file')")
    kind = _string(t["kind"], "[target].kind")
    if kind == "iso8608":
        miss = [k for k in ("road_class", "speed", "length", "seed") if k not in t]
        if miss:
            raise ProblemError(f"[target] kind = 'iso8608' needs {miss}")
        n_min = _number(t.get("n_min", 0.011), "[target].n_min")
        n_max = _number(t.get("n_max", 2.83), "[target].n_max")
        if not n_min < n_max:
            raise ProblemError(f"[target] needs n_min < n_max (spatial band, cycles/m), got {n_min} and {n_max}")
        geom: dict = {}
        for k in ("wheelbase", "track"):
            if k in t:
                geom[k] = _number(t[k], f"[target].{k}")
        if "positions" in t:
            pos = t["positions"]
            if not isinstance(pos, list) or not pos or not all(isinstance(p, list) and len(p) == 2 for p in pos):
                raise ProblemError(f"[target].positions must be a list of [x, y] pairs in m, got {pos!r:.80}")
            geom["positions"] = tuple(tuple(_number(x, f"[target].positions[{i}]") for x in p)
                                      for i, p in enumerate(pos))
            if geom.keys() & {"wheelbase", "track"}:
                raise ProblemError("[target] give either positions or wheelbase/track, not both")
        length = _number(t["length"], "[target].length")
        return TargetSpec(
            **geom,
            kind="iso8608", road_class=_string(t["road_class"], "[target].road_class"),
            speed=_number(t["speed"], "[target].speed"),
            length=length,
            seed=_integer(t["seed"], "[target].seed"),
            taper=_number(t.get("taper", 1.0), "[target].taper"), n_min=n_min, n_max=n_max,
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
            kw[k] = _number(t[k], f"[feedforward].{k}")
    if "weights" in t:
        kw["weights"] = _numbers(t["weights"], "[feedforward].weights")
    if "limits" in t:
        lim = _table(t["limits"], "[feedforward.limits]")
        _check_keys(lim, section_keys(LimitsSpec) | section_keys(QPOptions), "[feedforward.limits]")
        bounds = {k: _numbers(lim[k], f"[feedforward.limits].{k}", positive=True, allow_inf=True)
                  for k in section_keys(LimitsSpec) if k in lim}
        qp: dict = {}
        if "qp_solver" in lim:
            qp["qp_solver"] = _string(lim["qp_solver"], "[feedforward.limits].qp_solver")
        if "window" in lim:
            qp["window"] = _integer(lim["window"], "[feedforward.limits].window")
        if "preview" in lim:
            qp["preview"] = _integer(lim["preview"], "[feedforward.limits].preview")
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
        kw["Phi"] = _numbers(t["Phi"], "[controller].Phi")
    if "surface" in t:
        s = _table(t["surface"], "[controller.surface]")
        _check_keys(s, section_keys(SurfaceSpec), "[controller.surface]")
        if ("radius" in s) == ("S" in s):
            raise ProblemError("[controller.surface] needs exactly one of radius = r or S = [[...]]")
        if "radius" in s:
            if s["radius"] == "auto":
                kw["surface"] = SurfaceSpec(radius="auto")
            else:
                kw["surface"] = SurfaceSpec(radius=_number(s["radius"], "[controller.surface].radius"))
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
        if "radius" in o:
            ob["radius"] = _number(o["radius"], "[controller.observer].radius")
        if "L" in o:
            ob["L"] = _number_matrix(o["L"], "[controller.observer].L")
        kw["observer"] = ObserverSpec(**ob)
    if "anti_windup" in t:
        kw["anti_windup"] = _bool(t["anti_windup"], "[controller].anti_windup")
    if "design" in t:
        kw["design"] = _string(t["design"], "[controller].design", choices=("auto", "certified", "given"))
    if "estimator_leak" in t:
        kw["estimator_leak"] = _number(t["estimator_leak"], "[controller].estimator_leak")
    return ControllerSpec(**kw)


def _parse_identification(t, base) -> IdentificationSpec:
    _check_keys(t, section_keys(IdentificationSpec), "[identification]")
    kw: dict = {}
    if "order" in t:
        kw["order"] = _integer(t["order"], "[identification].order")
    if "horizon" in t:
        kw["horizon"] = _integer(t["horizon"], "[identification].horizon")
    if "method" in t:
        kw["method"] = _string(t["method"], "[identification].method", choices=("moesp", "n4sid"))
    if "feedthrough" in t:
        kw["feedthrough"] = _string(t["feedthrough"], "[identification].feedthrough",
                                    choices=("auto", "estimate", "zero"))
    if "gap" in t:
        kw["gap"] = _number(t["gap"], "[identification].gap")
    if "validate" in t:
        kw["validate"] = (base / _string(t["validate"], "[identification].validate")).resolve()
    if "validation_fraction" in t:
        kw["validation_fraction"] = _number(t["validation_fraction"], "[identification].validation_fraction")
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
        kw["samples"] = _integer(t["samples"], "[verify].samples")
    if "grid" in t:
        kw["grid"] = _integer(t["grid"], "[verify].grid")
    if "seed" in t:
        kw["seed"] = _integer(t["seed"], "[verify].seed")
    if "band" in t:
        kw["band"] = _band(t["band"], "[verify].band")
    if "noise" in t:
        kw["noise"] = _numbers(t["noise"], "[verify].noise")
    for k in ("u_min", "u_max"):
        if k in t:
            kw[k] = _numbers(t[k], f"[verify].{k}")
    if "rate_max" in t:
        kw["rate_max"] = _numbers(t["rate_max"], "[verify].rate_max")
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
        kw["alpha"] = _number(t["alpha"], "[baseline].alpha")
    if "beta" in t:
        kw["beta"] = _number(t["beta"], "[baseline].beta")
    if "coherence_min" in t:
        kw["coherence_min"] = _number(t["coherence_min"], "[baseline].coherence_min")
    if "band" in t:
        kw["band"] = _band(t["band"], "[baseline].band")
    if "band_power" in t:
        kw["band_power"] = _number(t["band_power"], "[baseline].band_power")
    if "iterations" in t:
        kw["iterations"] = _integer(t["iterations"], "[baseline].iterations")
    if "nperseg" in t:
        kw["nperseg"] = _integer(t["nperseg"], "[baseline].nperseg")
    if "ident_seconds" in t:
        kw["ident_seconds"] = _number(t["ident_seconds"], "[baseline].ident_seconds")
    if "ident_seed" in t:
        kw["ident_seed"] = _integer(t["ident_seed"], "[baseline].ident_seed")
    if "ident_rms" in t:
        kw["ident_rms"] = _number(t["ident_rms"], "[baseline].ident_rms")
    return BaselineSpec(**kw)


def _parse_acceptance(t) -> AcceptanceSpec:
    _check_keys(t, section_keys(AcceptanceSpec), "[acceptance]")
    kw: dict = {}
    if "vaf_min" in t:
        kw["vaf_min"] = _number(t["vaf_min"], "[acceptance].vaf_min", hi=100.0)
    for k in ("rms_error_max", "psd_tolerance_db", "window", "window_error_max", "basquin_exponent"):
        if k in t:
            kw[k] = _number(t[k], f"[acceptance].{k}", positive=True)
    if "psd_floor_db" in t:
        kw["psd_floor_db"] = _number(t["psd_floor_db"], "[acceptance].psd_floor_db", hi=0.0, hi_open=True)
    if "band" in t:
        kw["band"] = _band(t["band"], "[acceptance].band")
    if "damage_ratio" in t:
        kw["damage_ratio"] = _numbers(t["damage_ratio"], "[acceptance].damage_ratio", length=2, positive=True)
    return AcceptanceSpec(**kw)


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
    return Problem(
        name=name,
        description=_string(prob.get("description", ""), "[problem].description"),
        path=path,
        file_hash=file_hash,
        plant=plant,
        parameters=(_parse_parameters(data["parameters"]) if "parameters" in data else
                    ParameterSpec(model=FrozenMap(), system=FrozenMap(), box=FrozenMap(), units=FrozenMap())),
        target=_parse_target(data["target"], base) if "target" in data else None,
        feedforward=_parse_feedforward(data.get("feedforward", {})),
        controller=_parse_controller(data.get("controller", {})),
        identification=_parse_identification(data.get("identification", {}), base),
        verify=_parse_verify(data.get("verify", {})),
        baseline=baseline,
        acceptance=_parse_acceptance(_table(data.get("acceptance", {}), "[acceptance]")),
    )


#: largest problem file read, in bytes (matrices of MAX_STATES states written as expressions fit well below)
MAX_PROBLEM_BYTES = 32 * MIB


def load_problem(path: str | Path) -> Problem:
    """Read and validate a problem file (see ``problems/README.md``)."""
    path = Path(path)
    raw = read_bytes(path, what="problem file", error=ProblemError, max_bytes=MAX_PROBLEM_BYTES,
                     why="a problem file is a short TOML text")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ProblemError(f"{path.name} is not valid TOML: {exc}") from None
    except ValueError as exc:  # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        raise ProblemError(f"{path.name}: a number has too many digits ({str(exc).split(';')[0]}); every number of "
                           f"a problem file is a physical value: write it with at most 15 significant digits, "
                           f"e.g. 1.5e20") from None
    except RecursionError:
        raise ProblemError(f"{path.name} is nested too deeply to be a problem file") from None
    return parse_problem(data, path=path.resolve(), file_hash=hashlib.sha256(raw).hexdigest())
