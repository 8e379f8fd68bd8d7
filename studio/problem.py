"""Stage *load*: a TOML problem file -> a validated, immutable :class:`Problem` (SI units).

The schema is the table :data:`SCHEMA` (section -> key -> :class:`Key`); ``problems/README.md`` documents
it. Unknown sections or keys are rejected with the list of allowed ones; types and values are checked here,
so later stages can trust what they get.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from .errors import ProblemError

__all__ = ["Key", "SCHEMA", "Problem", "load_problem", "parse_problem"]


@dataclass(frozen=True)
class Key:
    """One allowed key: accepted Python types after TOML parsing, whether it is required, a description."""

    types: tuple
    required: bool = False
    doc: str = ""


_num = (int, float)
_list = (list,)

#: section -> key -> Key. Sections whose value is a free table of numbers (parameter values) map to None.
SCHEMA: dict[str, dict[str, Key] | None] = {
    "problem": {
        "name": Key((str,), True, "identifier used in reports"),
        "description": Key((str,), False, "free text"),
    },
    "plant": {
        "builder": Key((str,), False, "name of a built-in model, e.g. 'quarter_car' (or give A, B, C)"),
        "outputs": Key(_list, True, "output names, one per measured channel (p >= m)"),
        "ts": Key(_num, True, "sampling time in seconds"),
        "states": Key(_list, False, "state names (matrix form)"),
        "inputs": Key(_list, False, "input names (matrix form)"),
        "A": Key(_list, False, "continuous-time A: rows of numbers or expressions of the parameters"),
        "B": Key(_list, False, "continuous-time B"),
        "C": Key(_list, False, "output matrix C (y = C x)"),
        "rank_tol": Key(_num, False, "absolute tolerance of rank decisions (zeros, canonical form)"),
        "identify": Key((str,), False, "CSV record (header t, inputs, outputs) the design model is identified "
                        "from, path relative to the problem file; the builder/matrices then give the verified system"),
    },
    "parameters": {
        "model": Key((dict,), True, "nominal parameter values the design uses"),
        "system": Key((dict,), False, "true parameter values the verifier simulates (default: model)"),
        "box": Key((dict,), False, "name = [lo, hi] per uncertain parameter (default: spanned by model and system)"),
        "units": Key((dict,), False, "name = unit string, for reports"),
    },
    "target": {
        "kind": Key((str,), True, "'iso8608' (synthetic road through the system) or 'file' (CSV)"),
        "road_class": Key((str,), False, "ISO 8608 class A..H"),
        "speed": Key(_num, False, "vehicle speed, m/s"),
        "length": Key(_num, False, "record length, s"),
        "seed": Key((int,), False, "random seed of the road phases"),
        "taper": Key(_num, False, "fade in/out at both ends, s (default 1)"),
        "n_min": Key(_num, False, "lowest spatial frequency, cycles/m (default 0.011)"),
        "n_max": Key(_num, False, "highest spatial frequency, cycles/m (default 2.83)"),
        "file": Key((str,), False, "CSV target, path relative to the problem file (kind = 'file')"),
    },
    "feedforward": {
        "method": Key((str,), False, "'auto' or a method of studio.feedforward"),
        "reg": Key(_num, False, "dimensionless drive regularisation (default 1e-6)"),
        "reg_rate": Key(_num, False, "dimensionless drive-rate regularisation (default 0)"),
        "weights": Key(_list, False, "per-output weights (default 1/var of each target channel)"),
        "limits": Key((dict,), False, "drive bounds {displacement, velocity, acceleration} (drive units, one "
                      "number or one per input) and QP options {qp_solver, window, preview}"),
    },
    "controller": {
        "kinds": Key(_list, False, "controllers to design: any of 'smc', 'smc_de', 'smc_seo' (default all; [] = feed-forward only)"),
        "Phi": Key(_list, False, "reaching law diagonal (17), one entry per input, 0 <= phi < 1 (default 0)"),
        "surface": Key((dict,), False, "{radius = r} to design M, or {S = [[...]]} to give S (needed unless kinds = [])"),
        "observer": Key((dict,), False, "{poles = 'deadbeat'} (default), {radius = r} or {L = [[...]]}"),
        "estimator_leak": Key(_num, False, "leak 0 < λ <= 1 of the disturbance estimator (21): d[k] = λ d[k-1] + ... (default 1, the paper's)"),
    },
    "identification": {  # options of [plant].identify (studio.identify.identify_record)
        "order": Key((int,), False, "model order (default: gap rule on the singular values)"),
        "horizon": Key((int,), False, "block rows of the Hankel matrices (default 30)"),
        "method": Key((str,), False, "'moesp' (default) or 'n4sid'"),
        "feedthrough": Key((str,), False, "'auto' (default: D set to zero if negligible), 'estimate' or 'zero'"),
        "gap": Key(_num, False, "singular-value ratio the gap rule counts as a gap (default 3)"),
        "validate": Key((str,), False, "second CSV record for validation (default: hold out the end of the record)"),
        "validation_fraction": Key(_num, False, "fraction held out when no validate file is given (default 0.25)"),
        "remove_means": Key((bool,), False, "subtract the record means first (sensor offsets; default false)"),
        "blocking_zeros": Key(_list, False, "points z where H(z) = 0 is imposed, e.g. [1.0] for velocity/acceleration outputs"),
    },
    "verify": {  # the verifier over the box (studio.batch.VerifySettings; report.html)
        "points": Key(_list, False, "points of the box besides model and system: any of 'vertices', 'grid', 'random' (default ['vertices', 'random'])"),
        "samples": Key((int,), False, "number of random points (default 200)"),
        "grid": Key((int,), False, "values per parameter of the grid (default 3)"),
        "seed": Key((int,), False, "seed of the random points and of the measurement noise (default 0)"),
        "band": Key(_list, False, "evaluation band [lo, hi] in Hz (default [0.5, 50], at most 0.8 x Nyquist)"),
        "noise": Key(_list, False, "measurement noise std per output, in output units (default none)"),
        "u_min": Key(_list, False, "actuator stroke limit per input, lower (default none)"),
        "u_max": Key(_list, False, "actuator stroke limit per input, upper (default none)"),
        "rate_max": Key(_list, False, "actuator velocity limit per input, drive units per second (default none)"),
        "nonlinear": Key((dict,), False, "additive nonlinear plant terms: {state = {state = 'expr'}, output = "
                         "{output = 'expr'}, parameters = {name = value}}, expressions of state, input and parameter names"),
    },
    "baseline": {  # the drive-file iteration baseline (studio.twr.settings_from_problem)
        "alpha": Key(_num, False, "iteration gain, 0 < alpha <= 1 (default 0.7)"),
        "beta": Key(_num, False, "regularisation relative to the largest squared weighted gain in the band (default 1e-3)"),
        "coherence_min": Key(_num, False, "coherence below which an output is not used at a frequency (default 0.9)"),
        "band": Key(_list, False, "iteration band [lo, hi] Hz (default: 99.95 % of each target channel's power)"),
        "iterations": Key((int,), False, "updates after the initial drive (default 30)"),
        "nperseg": Key((int,), False, "FRF segment length in samples (default 4096)"),
        "ident_seconds": Key(_num, False, "length of the identification noise run in s (default 240)"),
        "ident_seed": Key((int,), False, "seed of the identification noise (default 0)"),
        "ident_rms": Key(_num, False, "RMS of the identification noise drive (default: RMS of the feed-forward drive)"),
    },
}

#: keys of [plant] that say where the model comes from; exactly one must be given ("A" stands for A, B, C)
PLANT_SOURCES = ["builder", "A"]

_SURFACE_KEYS = {"radius": "disk radius for the movable sliding eigenvalues", "S": "S given directly (m x p)"}
_LIMIT_KEYS = {"displacement": "|u| bound", "velocity": "|du/dt| bound", "acceleration": "|d2u/dt2| bound",
               "qp_solver": "osqp (default), proxqp or qrqp", "window": "samples kept per QP window",
               "preview": "samples of preview beyond the window"}
_OBSERVER_KEYS = {"poles": "'deadbeat' or a list of n-p poles", "radius": "spread real poles in [r/2, r]",
                  "L": "gain given directly ((n-p) x m)"}


def _freeze(x):
    if isinstance(x, dict):
        return MappingProxyType({k: _freeze(v) for k, v in x.items()})
    if isinstance(x, list):
        return tuple(_freeze(v) for v in x)
    return x


@dataclass(frozen=True)
class Problem:
    """A validated problem (immutable). Sections other than the typed fields are kept in :attr:`sections`.

    Attributes
    ----------
    name, description : str
    path : Path or None; file_hash : sha256 of the file bytes (provenance)
    ts : float; outputs : tuple of str
    params_model, params_system : mapping name -> float
    box : mapping name -> (lo, hi); every other parameter is fixed at its model value
    sections : mapping section -> mapping (read-only) of the raw, validated TOML
    """

    name: str
    description: str
    path: Path | None
    file_hash: str
    ts: float
    outputs: tuple
    params_model: Mapping[str, float]
    params_system: Mapping[str, float]
    box: Mapping[str, tuple]
    sections: Mapping[str, Any] = field(repr=False)

    def section(self, name: str) -> Mapping[str, Any]:
        return self.sections.get(name, MappingProxyType({}))

    def resolve(self, relpath: str) -> Path:
        """A path in the problem file, relative to the file's folder."""
        base = self.path.parent if self.path is not None else Path.cwd()
        return (base / relpath).resolve()


def _check_keys(table: Mapping, allowed: Mapping, where: str):
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ProblemError(
            f"unknown key(s) {unknown} in {where}; allowed keys: {sorted(allowed)}"
        )


def _number(v, where, *, positive=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ProblemError(f"{where} must be a finite number, got {v!r}")
    if positive and not float(v) > 0:
        raise ProblemError(f"{where} must be positive, got {v!r}")
    return float(v)


def _params(table, where) -> dict:
    if not isinstance(table, dict):
        raise ProblemError(f"{where} must be a table of name = number")
    return {k: _number(v, f"{where}.{k}") for k, v in table.items()}


def parse_problem(data: Mapping, *, path: Path | None = None, file_hash: str = "") -> Problem:
    """Validate the parsed TOML ``data`` and build a :class:`Problem`."""
    _check_keys(data, SCHEMA, "the problem file (top-level sections)")
    for sec, keys in SCHEMA.items():
        if sec not in data:
            if keys and any(k.required for k in keys.values()) and sec not in ("target",):
                raise ProblemError(f"missing section [{sec}]; it needs the keys {[k for k, v in keys.items() if v.required]}")
            continue
        table = data[sec]
        if not isinstance(table, dict):
            raise ProblemError(f"[{sec}] must be a table, got {type(table).__name__}")
        if keys is None:
            continue
        _check_keys(table, keys, f"[{sec}]")
        for k, spec in keys.items():
            if k not in table:
                if spec.required:
                    raise ProblemError(f"[{sec}] is missing the required key {k!r} ({spec.doc})")
                continue
            v = table[k]
            if isinstance(v, bool) and bool not in spec.types:
                raise ProblemError(f"[{sec}].{k} must be {'/'.join(t.__name__ for t in spec.types)}, got a boolean")
            if not isinstance(v, spec.types):
                raise ProblemError(
                    f"[{sec}].{k} must be {'/'.join(t.__name__ for t in spec.types)}, got {type(v).__name__} ({v!r:.60})"
                )
    prob = data["problem"]
    plant = data["plant"]
    ts = _number(plant["ts"], "[plant].ts", positive=True)
    outputs = tuple(plant["outputs"])
    if not outputs or not all(isinstance(o, str) for o in outputs):
        raise ProblemError("[plant].outputs must be a non-empty list of names")
    if len(set(outputs)) != len(outputs):
        raise ProblemError(f"[plant].outputs has repeated names: {list(outputs)}")
    has_matrices = any(k in plant for k in ("A", "B", "C"))
    # how the plant is given: exactly one source (more sources may be added to PLANT_SOURCES)
    sources = [k for k in PLANT_SOURCES if k in plant]
    if has_matrices and not all(k in plant for k in ("A", "B", "C")):
        raise ProblemError("[plant] matrix form needs all of A, B and C")
    if len(sources) != 1:
        raise ProblemError(
            f"[plant] must give exactly one of {list(PLANT_SOURCES)} (builder = 'quarter_car', or the matrices "
            f"A, B, C); found {sources or 'none'}"
        )

    params = data["parameters"]
    _check_keys(params, SCHEMA["parameters"], "[parameters]")
    model = _params(params["model"], "[parameters.model]")
    system = _params(params.get("system", model), "[parameters.system]")
    if set(system) != set(model):
        raise ProblemError(
            f"[parameters.system] must name the same parameters as [parameters.model]: "
            f"missing {sorted(set(model) - set(system))}, extra {sorted(set(system) - set(model))}"
        )
    if "box" in params:
        box = {}
        for k, v in params["box"].items():
            if k not in model:
                raise ProblemError(f"[parameters.box].{k} is not a parameter; parameters: {sorted(model)}")
            if not (isinstance(v, list) and len(v) == 2):
                raise ProblemError(f"[parameters.box].{k} must be [lo, hi], got {v!r}")
            lo, hi = (_number(x, f"[parameters.box].{k}") for x in v)
            if not lo <= hi:
                raise ProblemError(f"[parameters.box].{k} = [{lo}, {hi}] has lo > hi")
            if not (lo <= model[k] <= hi):
                raise ProblemError(f"[parameters.box].{k} = [{lo}, {hi}] must contain the model value {model[k]}")
            box[k] = (lo, hi)
    else:
        box = {k: (min(model[k], system[k]), max(model[k], system[k])) for k in model if model[k] != system[k]}

    if "target" in data:
        tgt = data["target"]
        kind = tgt["kind"]
        if kind == "iso8608":
            need = ["road_class", "speed", "length", "seed"]
            miss = [k for k in need if k not in tgt]
            if miss:
                raise ProblemError(f"[target] kind = 'iso8608' needs {miss}")
        elif kind == "file":
            if "file" not in tgt:
                raise ProblemError("[target] kind = 'file' needs file = 'path/to/target.csv'")
        else:
            raise ProblemError(f"[target].kind must be 'iso8608' or 'file', got {kind!r}")

    ctrl = data["controller"]
    kinds = ctrl.get("kinds", ["smc", "smc_de", "smc_seo"])
    bad = [k for k in kinds if k not in ("smc", "smc_de", "smc_seo")]
    if bad:
        raise ProblemError(f"[controller].kinds has unknown controller(s) {bad}; choose from ['smc', 'smc_de', 'smc_seo']")
    surf = ctrl.get("surface", {})
    if kinds and "surface" not in ctrl:
        raise ProblemError("[controller] needs a [controller.surface] table (radius = r or S = [[...]]) "
                           "unless kinds = [] (feed-forward only)")
    _check_keys(surf, _SURFACE_KEYS, "[controller.surface]")
    if kinds and ("radius" in surf) == ("S" in surf):
        raise ProblemError("[controller.surface] needs exactly one of radius = r or S = [[...]]")
    if "radius" in surf:
        r = _number(surf["radius"], "[controller.surface].radius")
        if not 0 <= r < 1:
            raise ProblemError(f"[controller.surface].radius must be in [0, 1), got {r}")
    _check_keys(data.get("feedforward", {}).get("limits", {}), _LIMIT_KEYS, "[feedforward.limits]")
    obs = ctrl.get("observer", {})
    _check_keys(obs, _OBSERVER_KEYS, "[controller.observer]")
    if len(obs) > 1:
        raise ProblemError("[controller.observer] takes one of poles, radius or L")
    if "estimator_leak" in ctrl:
        lk = _number(ctrl["estimator_leak"], "[controller].estimator_leak")
        if not 0 < lk <= 1:
            raise ProblemError(f"[controller].estimator_leak = {lk}: it must satisfy 0 < leak <= 1 (1 = the paper's estimator)")
    for i, ph in enumerate(ctrl.get("Phi", [])):
        ph = _number(ph, f"[controller].Phi[{i}]")
        if not 0 <= ph < 1:
            raise ProblemError(f"[controller].Phi[{i}] = {ph}: reaching-law entries must satisfy 0 <= phi < 1")

    return Problem(
        name=prob["name"],
        description=prob.get("description", ""),
        path=path,
        file_hash=file_hash,
        ts=ts,
        outputs=outputs,
        params_model=MappingProxyType(model),
        params_system=MappingProxyType(system),
        box=MappingProxyType(box),
        sections=_freeze({k: v for k, v in data.items()}),
    )


def load_problem(path) -> Problem:
    """Read and validate a problem file (see ``problems/README.md``)."""
    path = Path(path)
    if not path.is_file():
        raise ProblemError(f"problem file {str(path)!r} does not exist")
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ProblemError(f"{path.name} is not valid TOML: {exc}") from None
    return parse_problem(data, path=path.resolve(), file_hash=hashlib.sha256(raw).hexdigest())
