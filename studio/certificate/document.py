"""The certificate document (format ``studio-certificate/2``): the typed, frozen records and their strict parse.

:class:`Certificate` (the problem, sampling time, box and one :class:`Entry` per law), :class:`Entry` (the
claims, the physical radii, the proofs, the controller, the compared designs), :class:`Proof` (one proof record)
and :class:`ControllerData` (the certified law). Each record has ``parse`` (strict: every field of the format
present with its type, nesting and shape, every number finite, else :class:`~studio.errors.CertificateError`
naming the field) and ``to_json``. ``studio certify`` builds the document in :mod:`studio.lmi` and issues it with
:meth:`Certificate.issue` (stamped with the format and digest, then parsed: what is written is what the checker
reads); the checker (:mod:`studio.certificate.recheck`, :mod:`studio.certificate.claims`) reads only these
records. The constants of the format (tolerances, the names it allows) are here.

The parser is written out rather than with a JSON-schema library: the format's constraints are mostly relations
between fields (shapes that depend on the plant and controller orders, boxes that must contain their nominal
point), which a schema would not express, and it keeps the checker free of further dependencies.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

from ..errors import CertificateError
from ..files import MIB, read_bytes

if TYPE_CHECKING:
    from ..smc import Controller

FORMAT = "studio-certificate/2"
#: largest certificate file read: a generous cap (the paper problem's certificate is 0.4 MiB)
MAX_CERTIFICATE_BYTES = 256 * MIB
CHECK_TOL = 1e-9
"""Required positive slack of every LMI in a NumPy re-check, by the solver side (:mod:`studio.lmi`) and by
:func:`check` alike: ``λ_min(M_i) - δ_i ‖G‖₂ >= CHECK_TOL``; well below the solver margin
(``studio.lmi.analysis.DEFAULT_MARGIN = 1e-7``), well above rounding of the O(1) normalised blocks."""
MATRIX_RTOL = 1e-9
CONTROLLER_RTOL = 1e-7
"""The certified controller against the problem's design re-computed now: both come from the same
deterministic design code, so they agree to rounding (~1e-13); 1e-7 leaves room for another BLAS and
still tells a different design (a changed pole or surface moves the gains by > 1e-3)."""
RADIUS_RTOL = 1e-7
"""Stated physical spectral radii against the ones recomputed here (two ZOH and loop implementations
agree to ~1e-13 on these matrices)."""
BOX_RTOL = 1e-12
"""A proof's box against the problem's box scaled by its γ (the same IEEE formula gives equal floats)."""
PHYSICAL_GRID_MAX = 4096
"""Most points of a physical grid (and nodes of a cover) the checker recomputes; ``studio certify`` samples the
box corners (2^d points, 32 on the quarter car)."""
SCOPE_FULL = "the full closed-loop state"
SCOPE_RELATIVE = "the motion relative to the invariant z = 1 line"
"""The scope of a claim with one deflated z = 1 direction (k > 1: :func:`studio.cover.relative_scope`)."""
UNIT_TOL = 1e-9
"""A stated spectral radius within this of 1 is an eigenvalue on the unit circle ("not strictly stable"), above
it the loop is "unstable", below it strictly stable. What it separates: a loop eigenvalue that is exactly 1
(a z = 1 mode every plant of the box shares, e.g. the half car's two post offsets) comes out of ``eigvals`` as
1 ± a few 1e-16 (half_car_two_post without deflation: 1 + 4.4e-16 and 1 - 1.6e-15 at the nominal point; other
OpenBLAS kernels give 1 + 2e-16 to 1 + 2.7e-15 at the corners, 2-ulp perturbations of the loop matrix 1 - 1.7e-15
to 1 + 4.7e-15), so the side of 1 such a radius falls on is rounding noise; genuine departures from 1 are orders
larger (the quarter car's observer law 1.00095 at +30 % masses, the next eigenvalue of the half car 0.937).
Every decision between these words is :func:`reaches_unit_circle`, never a bare ``>= 1``."""


def reaches_unit_circle(rho: float) -> bool:
    """A spectral radius of 1 or above, within :data:`UNIT_TOL` (an eigenvalue on the unit circle counts however
    its last bits were rounded): no decay margin."""
    return rho >= 1.0 - UNIT_TOL


def _canonical(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def digest(cert: Mapping) -> str:
    """SHA-256 of the certificate content (every key except ``digest`` itself).

    Evidence of accidental edits only: anyone can recompute it (module docstring).
    """
    body = {k: v for k, v in cert.items() if k != "digest"}
    try:
        return hashlib.sha256(_canonical(body)).hexdigest()
    except (TypeError, ValueError) as exc:
        raise CertificateError(f"the certificate cannot be serialised as JSON ({exc}); it holds a value that is not "
                               f"a finite number, string, list or object") from None


def issue(cert: Mapping) -> dict:
    """Stamp a certificate dict with its format and digest (makes later accidental edits evident)."""
    out = dict(cert)
    out["format"] = FORMAT
    out["digest"] = digest(out)
    return out


def _reject_constant(name):
    raise CertificateError(
        f"the certificate contains the constant {name}; every number of a certificate is finite (a NaN or an "
        f"infinity is never written by `studio certify`): re-issue it with `studio certify`"
    )


def load(path: str | Path) -> dict:
    """Read a certificate file; raise :class:`CertificateError` if it is not one (never another error)."""
    path = Path(path)
    if path.is_dir():
        raise CertificateError(f"{path} is a directory, not a certificate file; give the certificate.json in it, "
                               f"e.g. {path / 'certificate.json'}")
    raw = read_bytes(path, what="certificate file", error=CertificateError, max_bytes=MAX_CERTIFICATE_BYTES,
                     hint="write one with `studio certify`", why="certificates of the largest problems are far smaller")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise CertificateError(f"{path} is a binary file, not a certificate (a certificate is UTF-8 JSON text "
                               f"written by `studio certify`)") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise CertificateError(f"{path} is not valid JSON ({exc}); it is not a certificate") from None
    except RecursionError:
        raise CertificateError(f"{path} is nested too deeply to be a certificate") from None
    except ValueError as exc:  # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        raise CertificateError(f"{path}: a number has too many digits ({str(exc).split(';')[0]}); `studio certify` "
                               f"never writes one: it is not a certificate") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or "controllers" not in data:
        raise CertificateError(
            f"{path} is not a {FORMAT} certificate (missing 'format' or 'controllers'); write one with `studio certify`"
        )
    return data


# ------------------------------------------------------------------------------------------ parsing


def _show(x) -> str:
    if isinstance(x, Mapping):
        return "an object"
    if isinstance(x, list):
        return "a list"
    if x is None:
        return "null"
    if isinstance(x, str):  # never echoed: a certificate's text is not the checker's to print
        return f"a string of {len(x)} characters"
    text = repr(x)
    return f"{type(x).__name__} {text[:60] + ('...' if len(text) > 60 else '')}"


def value_kind(x: object) -> str:
    """A stated value in a failure: a number as it is, anything else only by its kind (text is never echoed)."""
    if x is None or isinstance(x, bool | int | float):
        return repr(x)
    return "a list" if isinstance(x, list) else "an object" if isinstance(x, Mapping) else "a string"


def malformed(path: str, expected: str, found: object) -> CertificateError:
    return CertificateError(
        f"malformed certificate: {path} must be {expected}, found {_show(found)}; the file was not written by "
        f"`studio certify` or was edited by hand: re-issue it with `studio certify`"
    )


def _field(d: Mapping, key: str, path: str):
    if key not in d:
        raise CertificateError(f"malformed certificate: {path}.{key} is missing; re-issue the certificate with "
                               f"`studio certify`")
    return d[key]


_PARAMETER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,99}")
_PROBLEM_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")
_HEX = re.compile(r"[0-9a-f]{64}")
KINDS = ("smc", "smc_de", "smc_seo")
"""The laws a certificate may certify (:data:`studio.problem.CONTROLLER_KINDS`; kept here so that the checker
reads no problem module, and compared with it in tests)."""
DESIGNS = ("hand_picked", "pole_placement", "synthesised")
"""The compared designs of ``studio certify --synthesize`` (:func:`studio.lmi.synthesis.add_designs`)."""
SOLVER_STATUSES = ("optimal", "optimal_inaccurate", "infeasible", "infeasible_inaccurate", "unbounded",
                   "unbounded_inaccurate", "solver_error", "user_limit", "infeasible_or_unbounded")
"""Solver statuses the checker names in a failure (any other string is not echoed)."""
METHODS = ("qs", "pdlf")


_PATTERNS = {_PARAMETER: "a name of letters, digits and '_'",
             _PROBLEM_NAME: "a name of letters, digits, '_', '-' and '.'",
             _HEX: "64 lowercase hexadecimal digits (a SHA-256)"}


def _key(x, path, allowed=None, pattern=_PARAMETER) -> str:
    """A name of the format (a parameter, a law, a design, a hash): checked, so that what the checker prints of
    it is one of the names the format allows, never free text."""
    if not isinstance(x, str) or not (x in allowed if allowed is not None else pattern.fullmatch(x)):
        raise malformed(path, f"one of {list(allowed)}" if allowed is not None else _PATTERNS[pattern], x)
    return x


def _mapping(x, path) -> Mapping:
    if not isinstance(x, Mapping):
        raise malformed(path, "an object", x)
    return x


def _list(x, path) -> list:
    if not isinstance(x, list):
        raise malformed(path, "a list", x)
    return x


def _str(x, path, *, optional=False) -> str | None:
    if x is None and optional:
        return None
    if not isinstance(x, str):
        raise malformed(path, "a string" + (" or null" if optional else ""), x)
    return x


def _bool(x, path) -> bool:
    if not isinstance(x, bool):
        raise malformed(path, "true or false", x)
    return x


def _number(x, path, *, optional=False, positive=False) -> float | None:
    if x is None and optional:
        return None
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise malformed(path, "a number" + (" or null" if optional else ""), x)
    v = float(x)
    if not math.isfinite(v):
        raise malformed(path, "a finite number", x)
    if positive and v <= 0:
        raise malformed(path, "a positive number", x)
    return v


def _int(x, path, *, minimum=0) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or x < minimum:
        raise malformed(path, f"an integer >= {minimum}", x)
    return int(x)


def _array(x, path, shape) -> np.ndarray:
    """A finite float array of the given shape (None: any size); an empty one may be stored flat."""
    if isinstance(x, (str, bytes, Mapping)) or x is None or isinstance(x, bool):
        raise malformed(path, "a numeric array", x)
    try:
        a = np.asarray(x)
    except (ValueError, TypeError):
        raise malformed(path, "a rectangular numeric array", x) from None
    if a.size and a.dtype.kind not in "iuf":
        raise malformed(path, "a numeric array (numbers only, no strings, booleans or objects)", x)
    a = a.astype(float) if a.size else np.zeros(a.shape)
    if not np.isfinite(a).all():
        raise malformed(path, "an array of finite numbers", x)
    want = tuple(shape)
    if a.ndim == len(want) and all(w is None or w == s for w, s in zip(want, a.shape)):
        return a
    if a.size == 0 and None not in want and math.prod(want) == 0:
        return a.reshape(want)
    exp = "(" + ", ".join("any" if w is None else str(w) for w in want) + ")"
    raise CertificateError(f"malformed certificate: {path} has shape {a.shape}, expected {exp}; re-issue the "
                           f"certificate with `studio certify`")


def parse_box(x: object, path: str, *, ratios: bool = False) -> dict:
    """A box; its names are parameter names, or (``ratios``) the lift's ratio expressions."""
    d = _mapping(x, path)
    name = _str if ratios else _key
    names = [name(v, f"{path}.names[{i}]") for i, v in enumerate(_list(_field(d, "names", path), f"{path}.names"))]
    k = len(names)
    lo = _array(_field(d, "lo", path), f"{path}.lo", (k,))
    hi = _array(_field(d, "hi", path), f"{path}.hi", (k,))
    nom = _array(_field(d, "nominal", path), f"{path}.nominal", (k,))
    fixed = {_key(kk, f"{path}.fixed (a key)"): _number(v, f"{path}.fixed.{kk}")
             for kk, v in _mapping(d.get("fixed", {}), f"{path}.fixed").items()}
    if len(set(names)) != k:
        raise CertificateError(f"malformed certificate: {path}.names repeats a name ({names})")
    if (lo > hi).any() or (nom < lo - 1e-12 * np.abs(lo)).any() or (nom > hi + 1e-12 * np.abs(hi)).any():
        raise CertificateError(f"malformed certificate: {path} needs lo <= nominal <= hi, found lo = {lo.tolist()}, "
                               f"nominal = {nom.tolist()}, hi = {hi.tolist()}")
    return {"names": tuple(names), "lo": lo, "hi": hi, "nominal": nom, "fixed": fixed}


def box_dict(b: Mapping) -> dict:
    return {"names": list(b["names"]), "lo": np.asarray(b["lo"], float).tolist(),
            "hi": np.asarray(b["hi"], float).tolist(), "nominal": np.asarray(b["nominal"], float).tolist(),
            "fixed": dict(b.get("fixed", {}))}


@dataclass(frozen=True)
class ControllerData:
    """The certified controller of an entry (``controller``): the discrete LTI law ``(Ak, Bk, Ck, Dk)`` and the
    design data it was built from (surface ``S``, reaching law ``Phi``, observer gain ``L`` or None)."""

    Ak: np.ndarray
    Bk: np.ndarray
    Ck: np.ndarray
    Dk: np.ndarray
    S: np.ndarray
    Phi: np.ndarray
    L: np.ndarray | None
    raw: Mapping

    @property
    def nc(self) -> int:
        return self.Ak.shape[0]

    @classmethod
    def parse(cls, x: object, path: str = "controller") -> ControllerData:
        """The strict parse of a ``controller`` object (:class:`CertificateError` naming the field)."""
        return _controller(x, path)

    @classmethod
    def of(cls, K: Controller) -> ControllerData:
        """The record of a :class:`~studio.smc.Controller` (what ``studio certify`` stores of it)."""
        return _controller({
            "Ak": np.asarray(K.Ak).tolist(), "Bk": np.asarray(K.Bk).tolist(),
            "Ck": np.asarray(K.Ck).tolist(), "Dk": np.asarray(K.Dk).tolist(),
            "S": np.asarray(K.S).tolist(), "Phi": np.asarray(K.Phi).tolist(),
            "L": None if K.L is None else np.asarray(K.L).tolist(),
        }, "controller")

    def to_json(self) -> dict:
        """The JSON object of the record (a fresh copy)."""
        return copy.deepcopy(dict(self.raw))


def _controller(x, path) -> ControllerData:
    d = _mapping(x, path)
    Dk = _array(_field(d, "Dk", path), f"{path}.Dk", (None, None))
    m, p = Dk.shape
    if m == 0 or p == 0:
        raise malformed(f"{path}.Dk", "a non-empty (m, p) matrix", d["Dk"])
    ak = _field(d, "Ak", path)
    nc = len(ak) if isinstance(ak, list) and ak and isinstance(ak[0], list) else 0
    Ak = _array(ak, f"{path}.Ak", (nc, nc))
    Bk = _array(_field(d, "Bk", path), f"{path}.Bk", (nc, p))
    Ck = _array(_field(d, "Ck", path), f"{path}.Ck", (m, nc))
    S = _array(_field(d, "S", path), f"{path}.S", (None, None))
    Phi = _array(_field(d, "Phi", path), f"{path}.Phi", (None, None))
    L = None if d.get("L") is None else _array(d["L"], f"{path}.L", (None, None))
    return ControllerData(Ak, Bk, Ck, Dk, S, Phi, L, d)


@dataclass(frozen=True)
class Proof:
    """One proof record of an entry (``proofs[i]``), parsed strictly: the set (``box`` scaled by ``gamma``), the
    lift, grid, remainder bounds, transform, node matrices, Lyapunov data and multipliers at ``rate`` by
    ``method``, and the solver's ``status`` (evidence only). ``raw`` is the JSON object it was parsed from."""

    index: int
    path: str
    gamma: float
    rate: float
    method: str
    box: dict
    basis: tuple
    phi_box: dict
    X0: np.ndarray
    Xk: np.ndarray
    C0: np.ndarray
    Ck: np.ndarray
    coefficients: list
    n: int
    m: int
    p: int
    Ts: float
    lift_proof: str
    counts: list
    nodes: np.ndarray
    cells: list
    remainder_kind: str
    entries: np.ndarray
    T: np.ndarray
    V: np.ndarray
    R: np.ndarray
    V0: np.ndarray
    matrices: np.ndarray
    closed_loop: np.ndarray
    P: list
    G: np.ndarray | None
    ell: np.ndarray
    lam: np.ndarray
    status: str
    raw: Mapping
    monomials: np.ndarray | None = None

    @property
    def deflated(self) -> bool:
        return self.V0.shape[1] > 0

    @classmethod
    def parse(cls, x: object, controller: ControllerData, *, index: int = 0, path: str = "proof") -> Proof:
        """The strict parse of a proof record of an entry with this ``controller``."""
        return _proof(x, index, path, controller)

    def to_json(self) -> dict:
        """The JSON object of the record (a fresh copy)."""
        return copy.deepcopy(dict(self.raw))


def _proof(x, i, path, ctrl: ControllerData) -> Proof:
    d = _mapping(x, path)
    method = _str(_field(d, "method", path), f"{path}.method")
    if method not in ("qs", "pdlf"):
        raise malformed(f"{path}.method", "'qs' or 'pdlf'", method)
    gamma = _number(_field(d, "gamma", path), f"{path}.gamma", positive=True)
    rate = _number(_field(d, "rate", path), f"{path}.rate", positive=True)
    box = parse_box(_field(d, "box", path), f"{path}.box")
    lp = f"{path}.lift"
    lift = _mapping(_field(d, "lift", path), lp)
    n, m, p = (_int(_field(lift, k, lp), f"{lp}.{k}", minimum=1) for k in ("n", "m", "p"))
    if (m, p) != ctrl.Dk.shape:
        raise CertificateError(f"malformed certificate: {lp} has m = {m} inputs and p = {p} outputs, the controller's "
                               f"Dk is {ctrl.Dk.shape}")
    Ts = _number(_field(lift, "Ts", lp), f"{lp}.Ts", positive=True)
    basis = tuple(_str(v, f"{lp}.basis[{j}]") for j, v in enumerate(_list(_field(lift, "basis", lp), f"{lp}.basis")))
    r, q = len(basis), n + m
    phi_box = parse_box(_field(lift, "phi_box", lp), f"{lp}.phi_box", ratios=True)
    if phi_box["names"] != basis:
        raise CertificateError(f"malformed certificate: {lp}.phi_box.names are not the lift basis (the ratios the "
                               f"phi-box is over); re-issue the certificate with `studio certify`")
    monomials = None
    if lift.get("monomials") is not None:  # multi-affine lift: 0/1 exponents of its terms in the r coordinates
        monomials = _array(lift["monomials"], f"{lp}.monomials", (None, r))
        if not np.isin(monomials, (0.0, 1.0)).all():
            raise malformed(f"{lp}.monomials", "rows of 0/1 exponents", lift["monomials"])
    nt = r if monomials is None else monomials.shape[0]
    X0 = _array(_field(lift, "X0", lp), f"{lp}.X0", (q, q))
    Xk = _array(_field(lift, "Xk", lp), f"{lp}.Xk", (nt, q, q))
    C0 = _array(_field(lift, "C0", lp), f"{lp}.C0", (p, n))
    Ck = _array(_field(lift, "Ck", lp), f"{lp}.Ck", (nt, p, n))
    rows = _list(_field(lift, "coefficients", lp), f"{lp}.coefficients")
    if len(rows) != n * n + n * m + p * n:
        raise CertificateError(f"malformed certificate: {lp}.coefficients has {len(rows)} rows, expected "
                               f"n n + n m + p n = {n * n + n * m + p * n}")
    coefficients = []
    for a, row in enumerate(rows):
        row = _list(row, f"{lp}.coefficients[{a}]")
        if len(row) != 1 + nt:
            raise CertificateError(f"malformed certificate: {lp}.coefficients[{a}] has {len(row)} entries, expected "
                                   f"1 + {nt}")
        for b, s in enumerate(row):
            try:
                Fraction(_str(s, f"{lp}.coefficients[{a}][{b}]"))
            except (ValueError, ZeroDivisionError):
                raise malformed(f"{lp}.coefficients[{a}][{b}]", "an exact fraction such as '-3/40'", s) from None
        coefficients.append(list(row))
    lift_proof = _str(lift.get("proof", ""), f"{lp}.proof")
    gp = f"{path}.grid"
    grid = _mapping(_field(d, "grid", path), gp)
    counts = [_int(k, f"{gp}.counts[{j}]", minimum=1) for j, k in enumerate(_list(_field(grid, "counts", gp),
                                                                                  f"{gp}.counts"))]
    if len(counts) != r:
        raise CertificateError(f"malformed certificate: {gp}.counts has {len(counts)} entries, the lift has {r} ratios")
    if math.prod(counts) > 10**6:
        raise CertificateError(f"malformed certificate: {gp}.counts {counts} asks for more than 10^6 nodes")
    nodes = _array(_field(grid, "nodes", gp), f"{gp}.nodes", (None, r))
    cells = []
    for c, cell in enumerate(_list(_field(grid, "cells", gp), f"{gp}.cells")):
        cells.append([_int(v, f"{gp}.cells[{c}][{j}]") for j, v in enumerate(_list(cell, f"{gp}.cells[{c}]"))])
    rp = f"{path}.remainder"
    rem = _mapping(_field(d, "remainder", path), rp)
    nc = ctrl.nc
    ncl = n + nc
    remainder_kind = _str(_field(rem, "kind", rp), f"{rp}.kind")
    entries = _array(_field(rem, "entries", rp), f"{rp}.entries", (None, n, ncl))
    tp = f"{path}.transform"
    tr = _mapping(_field(d, "transform", path), tp)
    T = _array(_field(tr, "scaling", tp), f"{tp}.scaling", (ncl,))
    V = _array(_field(tr, "basis", tp), f"{tp}.basis", (ncl, None))
    k = V.shape[1]
    R = _array(tr.get("lyapunov_transform", np.eye(k).tolist()), f"{tp}.lyapunov_transform", (k, k))
    V0 = _array(_field(tr, "deflated", tp), f"{tp}.deflated", (ncl, None))
    matrices = _array(_field(d, "matrices", path), f"{path}.matrices", (None, k, k))
    closed_loop = _array(_field(d, "closed_loop", path), f"{path}.closed_loop", (None, ncl, ncl))
    P = [_array(v, f"{path}.P[{j}]", (k, k)) for j, v in enumerate(_list(_field(d, "P", path), f"{path}.P"))]
    G = None if d.get("G") is None else _array(d["G"], f"{path}.G", (k, k))
    mp = f"{path}.multipliers"
    mult = _mapping(_field(d, "multipliers", path), mp)
    ell = _array(_field(mult, "ell", mp), f"{mp}.ell", (None, None))
    lam = _array(_field(mult, "lam", mp), f"{mp}.lam", (None, None))
    solver = _mapping(_field(d, "solver", path), f"{path}.solver")
    status = _str(solver.get("status"), f"{path}.solver.status", optional=True)
    return Proof(i, path, gamma, rate, method, box, basis, phi_box, X0, Xk, C0, Ck, coefficients, n, m, p, Ts,
                  lift_proof, counts, nodes, cells, remainder_kind, entries, T, V, R, V0, matrices, closed_loop, P, G,
                  ell, lam, str(status), d, monomials)


@dataclass(frozen=True)
class Entry:
    """What one controller entry (``controllers.<kind>``, or a compared design ``designs.<name>``) states, parsed
    strictly: the claims (``strict``, ``rate``, ``complement_rate``, ``gamma``, ``scope``, ``unit_circle_mode``),
    the physical radii, the proofs, the controller and the compared designs (name -> Entry, or None where the
    design is absent: the paper's surface does not apply, or no synthesised design was found). Every claim is
    stated, none is trusted: :func:`check` re-derives them. ``raw`` is the JSON object it was parsed from."""

    label: str
    kind: str
    method: str | None
    strict: bool
    rate: float | None
    complement_rate: float | None
    gamma: float | None
    scope: str | None
    unit_circle_mode: str | None
    why_no_rate: str | None
    physical: dict | None
    node_radius: float | None
    proofs: tuple
    controller: ControllerData
    designs: Mapping[str, Entry | None]
    summary: Mapping | None
    raw: Mapping

    @classmethod
    def parse(cls, x: object, kind: str, box_names: Iterable[str], *, label: str | None = None,
              path: str | None = None) -> Entry:
        """The strict parse of an entry of the law ``kind`` over a box with these parameter names."""
        return _entry(x, label or kind, kind, path or f"controllers.{kind}", tuple(box_names))

    def to_json(self) -> dict:
        """The JSON object of the record (a fresh copy)."""
        return copy.deepcopy(dict(self.raw))


def _physical(x, path, names) -> dict | None:
    if x is None:
        return None
    d = _mapping(x, path)
    at = d.get("at")
    if at is not None:
        at = {_key(k, f"{path}.at (a key)"): _number(v, f"{path}.at.{k}")
              for k, v in _mapping(at, f"{path}.at").items()}
        if set(at) != set(names):
            raise CertificateError(f"malformed certificate: {path}.at names {sorted(at)}, the box has {list(names)}")
    dropped = d.get("dropped_unit")
    return {"grid": _int(_field(d, "grid", path), f"{path}.grid", minimum=1),
            "max_spectral_radius": _number(_field(d, "max_spectral_radius", path), f"{path}.max_spectral_radius"),
            "at": at, "nominal_radius": _number(_field(d, "nominal_radius", path), f"{path}.nominal_radius"),
            "dropped_unit": None if dropped is None else _int(dropped, f"{path}.dropped_unit")}


def _entry(x, label, kind, path, box_names) -> Entry:
    d = _mapping(x, path)
    ctrl = _controller(_field(d, "controller", path), f"{path}.controller")
    proofs = tuple(_proof(pr, i, f"{path}.proofs[{i}]", ctrl)
                   for i, pr in enumerate(_list(d.get("proofs", []), f"{path}.proofs")))
    nodes = d.get("nodes")
    node_radius = None
    if nodes is not None:
        node_radius = _number(_mapping(nodes, f"{path}.nodes").get("max_spectral_radius"),
                              f"{path}.nodes.max_spectral_radius", optional=True)
    designs: dict = {}
    summary = None
    if d.get("designs") is not None:
        for name, e in _mapping(d["designs"], f"{path}.designs").items():
            name = _key(name, f"{path}.designs (a key)", DESIGNS + ("summary",))
            dp = f"{path}.designs.{name}"
            if name == "summary":
                summary = {_key(k, f"{dp} (a key)", DESIGNS): _mapping(v, f"{dp}.{k}")
                           for k, v in _mapping(e, dp).items()}
            elif isinstance(e, Mapping) and "controller" in e:
                designs[str(name)] = _entry(e, f"{label}/{name}", kind, dp, box_names)
            elif isinstance(e, Mapping) and "note" in e:
                _str(e["note"], f"{dp}.note")  # the reason, in the writer's words: never kept, never printed
                designs[str(name)] = None
            else:
                raise malformed(dp, "a design entry (with 'controller') or a note", e)
    return Entry(
        label=label, kind=kind,
        method=None if d.get("method") is None else _key(d["method"], f"{path}.method", METHODS),
        strict=_bool(_field(d, "strict", path), f"{path}.strict"),
        rate=_number(_field(d, "rate", path), f"{path}.rate", optional=True),
        complement_rate=_number(d.get("complement_rate"), f"{path}.complement_rate", optional=True),
        gamma=_number(_field(d, "gamma", path), f"{path}.gamma", optional=True),
        scope=_str(d.get("scope"), f"{path}.scope", optional=True),
        unit_circle_mode=_str(d.get("unit_circle_mode"), f"{path}.unit_circle_mode", optional=True),
        why_no_rate=_str(d.get("why_no_rate"), f"{path}.why_no_rate", optional=True),
        physical=_physical(d.get("physical"), f"{path}.physical", box_names),
        node_radius=node_radius, proofs=proofs, controller=ctrl, designs=designs, summary=summary, raw=d,
    )


@dataclass(frozen=True)
class Certificate:
    """A certificate (format :data:`FORMAT`), parsed strictly: the problem it is about (name, file, file hash),
    the sampling time, the parameter box and one :class:`Entry` per certified law (``entries``, kind -> Entry).

    Built only by :meth:`parse` (a JSON object), :meth:`from_json` (a file) or :meth:`issue` (``studio certify``
    stamps the object it built with the format and digest, then parses it: what is written is what the checker
    reads). ``text`` is the document as written to disk (:meth:`to_json`); :meth:`document` decodes a fresh
    copy of it. The record states claims; :func:`check` proves or refutes them.
    """

    problem: str
    problem_file: str | None
    problem_hash: str | None
    ts: float
    box: dict
    entries: Mapping[str, Entry]
    digest: str
    total_time: float | None
    text: str

    @property
    def controllers(self) -> Mapping[str, Entry]:
        """kind -> :class:`Entry` (the certified laws)."""
        return self.entries

    @classmethod
    def parse(cls, document: Mapping) -> Certificate:
        """The strict parse of a certificate object: every field of the format present with its type, nesting and
        shape, every number finite, else :class:`CertificateError` naming the field (the claims are not checked)."""
        return _document(document)

    @classmethod
    def from_json(cls, path: str | Path) -> Certificate:
        """Read and parse a certificate file (:func:`load`, :meth:`parse`)."""
        return _document(load(path))

    @classmethod
    def issue(cls, document: Mapping) -> Certificate:
        """Stamp a certificate object with its format and digest (:func:`issue`) and parse it."""
        return _document(issue(document))

    def document(self) -> dict:
        """The JSON object (a fresh copy: the record cannot be changed through it)."""
        return json.loads(self.text)

    def to_json(self, path: str | Path | None = None) -> str | Path:
        """The document as JSON text; with ``path``, written there (folders created) and the path returned."""
        if path is None:
            return self.text
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.text)
        return path


def _document(cert: Mapping) -> Certificate:
    if isinstance(cert, Certificate):
        return cert
    if not isinstance(cert, Mapping):
        raise malformed("the certificate", "a JSON object", cert)
    if cert.get("format") != FORMAT:
        raise CertificateError(f"the document is not a {FORMAT} certificate (format {_show(cert.get('format'))}); "
                               f"write one with `studio certify`")
    dig = _key(_field(cert, "digest", "certificate"), "digest", pattern=_HEX)
    box = parse_box(_field(cert, "box", "certificate"), "box")
    entries = {}
    for kind, e in _mapping(_field(cert, "controllers", "certificate"), "controllers").items():
        kind = _key(kind, "controllers (a key)", KINDS)
        entries[kind] = _entry(e, kind, kind, f"controllers.{kind}", box["names"])
    problem_hash = cert.get("problem_hash")
    if problem_hash is not None:
        _key(problem_hash, "problem_hash", pattern=_HEX)
    timing = cert.get("timing")
    total = _number(timing.get("total"), "timing.total", optional=True) if isinstance(timing, Mapping) else None
    try:
        text = json.dumps(cert, indent=1, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise CertificateError(f"the certificate cannot be serialised as JSON ({exc}); it holds a value that is not "
                               f"a finite number, string, list or object") from None
    return Certificate(
        problem=_key(_field(cert, "problem", "certificate"), "problem", pattern=_PROBLEM_NAME),
        problem_file=_str(cert.get("problem_file"), "problem_file", optional=True),
        problem_hash=problem_hash,
        ts=_number(_field(cert, "ts", "certificate"), "ts", positive=True), box=box,
        entries=MappingProxyType(entries), digest=dig, total_time=total, text=text,
    )


def validate(cert: Mapping) -> None:
    """Raise :class:`CertificateError` (naming the field) unless ``cert`` is a well-formed certificate.

    Well-formed: every field of the format present with its type, nesting and shape, every number finite.
    It says nothing about whether the claims hold (that is :func:`check`).
    """
    _document(cert)
