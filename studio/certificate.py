"""Stage *certify* (checker side): the certificate value and its re-verification without any solver.

A certificate (JSON) states, per controller, what is proven over the problem's parameter box
(``strict``, ``rate``, ``complement_rate``, ``gamma``, ``unit_circle_mode``, ``scope``) and carries one
*proof* record per claim: the φ-lift of the plant and its box, the grid and cells, the entrywise remainder
bound per cell, the coordinate transform (scaling, deflation basis, Lyapunov coordinates), the closed-loop
and certificate matrices at the nodes, the Lyapunov matrices ``P`` (and slack ``G``), the row/column
multipliers of the remainder, and the solver's evidence (status, timings, versions). With
``studio certify --synthesize`` each controller entry also carries ``designs`` (hand-picked, pole
placement, synthesised), each an entry of the same form with its own proofs.

:func:`check` trusts none of it. It imports NumPy/SciPy only (never cvxpy; the re-derivation from the
problem file uses CasADi through :mod:`studio.plant`, still no solver) and:

1. parses the whole document first (:func:`validate`): every field has the type, nesting and shape the
   format prescribes and every number is finite, else :class:`CertificateError` (exit 2) naming the
   field; nothing below ever sees a malformed value;
2. rebuilds the closed-loop matrices at every node from the stored lift and controller
   (``[[A + B Dk C, B Ck], [Bk C, Ak]]``, ZOH by ``scipy.linalg.expm``), and, against the problem, also
   through ``studio.loop.closed_loop_matrix``; the stored lift must be the one re-derived from the
   problem's plant over the proof's box (same basis, matrices and exact coefficients) and its φ-box
   must contain the re-derived one;
3. recomputes the grid, the certificate matrices, the deflation and the entrywise remainder bound of every
   cell, which may not exceed the stored one; for each of the k deflated z = 1 directions (one per drive on a
   multi-post rig) it re-derives the exact invariance argument (cover.py, step 4): on the whole φ-box through
   the exact lift, or on the physical box as a rational identity of the problem's plant (without the problem
   file only its floating-point part, and the check says so);
4. re-checks every LMI at the stated rate with the stored Lyapunov matrices and multipliers: the
   multiplier LMI ``λ_min >= tol`` and the side condition ``λ_min >= 0`` of :mod:`studio.lmi.analysis`
   (docs/methods.md §2.1, §2.2, structured remainder) at every node;
5. re-derives every headline claim from the proofs that passed (for every compared design too):

   - a proof is *of the box scaled by γ* only if its parameter box is the problem's box scaled by
     exactly its γ about the nominal point (the scaled box is recomputed here and compared);
   - ``rate`` needs a proof on the whole box (γ = 1) of the full state (nothing deflated) at that rate,
     and ``strict`` is true exactly when there is one with rate < 1; ``complement_rate`` the same with
     the z = 1 directions deflated (every proof the same number k); ``unit_circle_mode`` and ``scope`` must
     say which of the two it is (and, for k > 1, the subspace of k directions);
   - ``gamma`` is the largest γ of the proofs (None only when the margin was not searched);
   - "no certificate" must be consistent: no rate or γ stated without a proof, ``why_no_rate`` present
     exactly when nothing holds on the whole box, and (against the problem) the stated physical spectral
     radii (``physical``: the corners of the box, the nominal point) are recomputed from the plant;
6. against the problem the certificate names (:class:`ProblemData`, built by
   :func:`studio.pipeline.check`): the problem name and file hash, the sampling time, the box and each
   certified controller (it must be the problem's design of that law).

The content digest (SHA-256 of the document) is kept as evidence of *accidental* edits, truncation or
corruption: a file that differs from what ``studio certify`` wrote is reported as such. It proves nothing
against a deliberate forgery, since anyone can recompute a plain SHA-256 after editing; the
re-derivation above is the proof, and a forged claim fails it whatever the digest says.

:func:`check` returns a :class:`CheckResult`: per law one sentence of what is proven (with the numbers
of the entry, rounded in the safe direction: decay rates up, margins down), one verdict line, and the
failures (the failing node, its φ point, the LMI and its eigenvalue when an LMI does not hold). Without
the problem (``studio check --no-rebuild``) the verdict says that only the stored data were checked.

The parser is written out here rather than with a JSON-schema library: the format's constraints are
mostly relations between fields (shapes that depend on the plant and controller orders, boxes that must
contain their nominal point), which a schema would not express, and it keeps the checker free of
further dependencies.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from decimal import ROUND_CEILING, ROUND_FLOOR, Decimal
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla

from .box import Box, grid_cells
from .errors import CertificateError, StudioError
from .symbolic import interval_eval

__all__ = [
    "FORMAT",
    "Certificate",
    "CheckResult",
    "LawResult",
    "Failure",
    "ProblemData",
    "digest",
    "issue",
    "load",
    "validate",
    "check",
    "CHECK_TOL",
    "UNIT_TOL",
    "drop_unit_eigenvalues",
    "reaches_unit_circle",
]

FORMAT = "studio-certificate/2"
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


@dataclass(frozen=True)
class Certificate:
    """A certificate value: the JSON document, with I/O. ``data`` is the dict written to disk."""

    data: Mapping[str, Any]

    @property
    def problem(self) -> str:
        return str(self.data.get("problem"))

    @property
    def controllers(self) -> Mapping[str, Any]:
        return self.data.get("controllers", {})

    def to_json(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.data, indent=1, allow_nan=False))
        return path

    @classmethod
    def from_json(cls, path) -> Certificate:
        return cls(load(path))


def _reject_constant(name):
    raise CertificateError(
        f"the certificate contains the constant {name}; every number of a certificate is finite (a NaN or an "
        f"infinity is never written by `studio certify`): re-issue it with `studio certify`"
    )


def load(path) -> dict:
    """Read a certificate file; raise :class:`CertificateError` if it is not one (never another error)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CertificateError(f"certificate file {path} does not exist; write one with `studio certify`") from None
    except IsADirectoryError:
        raise CertificateError(f"{path} is a directory, not a certificate file; give the certificate.json in it, "
                               f"e.g. {path / 'certificate.json'}") from None
    except OSError as exc:
        raise CertificateError(f"certificate file {path} cannot be read ({exc.strerror or exc})") from None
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
    if not isinstance(data, dict) or data.get("format") != FORMAT or "controllers" not in data:
        raise CertificateError(
            f"{path} is not a {FORMAT} certificate (missing 'format' or 'controllers'); write one with `studio certify`"
        )
    return data


@dataclass(frozen=True)
class Failure:
    """One thing that does not hold."""

    controller: str
    proof: int | None
    what: str
    node: int | None = None
    point: list | None = None
    eigenvalue: float | None = None

    def __str__(self) -> str:
        s = f"[{self.controller}" + (f", proof {self.proof}" if self.proof is not None else "") + f"] {self.what}"
        if self.node is not None:
            s += f" at node {self.node}"
        if self.point is not None:
            s += f" (phi = {np.round(self.point, 6).tolist()})"
        if self.eigenvalue is not None:
            s += f": eigenvalue {self.eigenvalue:.6g}"
        return s


@dataclass(frozen=True)
class LawResult:
    """What one controller entry proves, re-derived from its proofs (one line of :meth:`CheckResult.summary`).

    ``status``: ``"strict"`` (whole box, full state, rate < 1), ``"relative"`` (whole box, relative to the
    invariant z = 1 line, rate < 1), ``"stable"`` (whole box at rate 1 only), ``"scaled"`` (only a box
    scaled by γ < 1), ``"none"`` (nothing proven), ``"failed"`` (a claim does not hold). ``rate``,
    ``complement_rate`` and ``gamma`` are the entry's numbers (re-derived when the status is not failed).
    """

    label: str
    status: str
    statement: str
    rate: float | None = None
    complement_rate: float | None = None
    gamma: float | None = None


@dataclass(frozen=True)
class ProblemData:
    """The problem a certificate is checked against, as :func:`studio.pipeline.check` derives it.

    Attributes
    ----------
    name : str
        ``[problem].name``.
    file : str or None
        The problem file (absolute path).
    file_hash : str
        SHA-256 of the problem file's bytes.
    ts : float
        Sampling time in s.
    box : Mapping
        The problem's parameter box (``Box.to_dict()``: names, lo, hi, nominal, fixed; SI units).
    plant : SymbolicPlant
        The CasADi plant of the problem.
    controllers : Mapping
        kind -> the :class:`~studio.smc.Controller` the problem file designs now.
    rebuild : callable or None
        Where the problem's laws are the certified design of ``studio run`` (chosen by LMI synthesis and
        simulation over the box, which needs a solver): ``rebuild(kind, S, Phi, L, Ak)`` builds the law of that
        kind on the problem's model from a certificate's design data (surface S, Φ, observer gain L, and for
        the estimator law its leak, read from ``Ak``), without a solver; the certified controller must equal it.
        None: the certified controller must be ``controllers[kind]``.
    """

    name: str
    file: str | None
    file_hash: str
    ts: float
    box: Mapping
    plant: Any
    controllers: Mapping
    rebuild: Any = None


@dataclass(frozen=True)
class CheckResult:
    """Outcome of :func:`check`: ``valid`` iff no failure.

    ``verdict`` is one line saying what was checked and what holds; ``laws`` one :class:`LawResult` per
    controller entry (and per compared design); ``checked`` lists what was verified; ``rebuilt`` is True
    when the plant, box and controllers were re-derived from the problem file.
    """

    valid: bool
    failures: tuple = ()
    checked: tuple = ()
    rebuilt: bool = False
    laws: tuple = ()
    verdict: str = ""
    problem_file: str | None = None

    def summary(self) -> str:
        lines = [self.verdict or ("VALID" if self.valid else "INVALID")]
        lines += ["  " + law.statement for law in self.laws]
        lines += ["  ok: " + c for c in self.checked]
        lines += ["  FAIL: " + str(f) for f in self.failures]
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------ parsing


def _show(x) -> str:
    if isinstance(x, Mapping):
        return "an object"
    if isinstance(x, list):
        return "a list"
    if x is None:
        return "null"
    text = repr(x)
    return f"{type(x).__name__} {text[:60] + ('...' if len(text) > 60 else '')}"


def _malformed(path: str, expected: str, found) -> CertificateError:
    return CertificateError(
        f"malformed certificate: {path} must be {expected}, found {_show(found)}; the file was not written by "
        f"`studio certify` or was edited by hand: re-issue it with `studio certify`"
    )


def _field(d: Mapping, key: str, path: str):
    if key not in d:
        raise CertificateError(f"malformed certificate: {path}.{key} is missing; re-issue the certificate with "
                               f"`studio certify`")
    return d[key]


def _mapping(x, path) -> Mapping:
    if not isinstance(x, Mapping):
        raise _malformed(path, "an object", x)
    return x


def _list(x, path) -> list:
    if not isinstance(x, list):
        raise _malformed(path, "a list", x)
    return x


def _str(x, path, *, optional=False) -> str | None:
    if x is None and optional:
        return None
    if not isinstance(x, str):
        raise _malformed(path, "a string" + (" or null" if optional else ""), x)
    return x


def _bool(x, path) -> bool:
    if not isinstance(x, bool):
        raise _malformed(path, "true or false", x)
    return x


def _number(x, path, *, optional=False, positive=False) -> float | None:
    if x is None and optional:
        return None
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise _malformed(path, "a number" + (" or null" if optional else ""), x)
    v = float(x)
    if not math.isfinite(v):
        raise _malformed(path, "a finite number", x)
    if positive and v <= 0:
        raise _malformed(path, "a positive number", x)
    return v


def _int(x, path, *, minimum=0) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or x < minimum:
        raise _malformed(path, f"an integer >= {minimum}", x)
    return int(x)


def _array(x, path, shape) -> np.ndarray:
    """A finite float array of the given shape (None: any size); an empty one may be stored flat."""
    if isinstance(x, (str, bytes, Mapping)) or x is None or isinstance(x, bool):
        raise _malformed(path, "a numeric array", x)
    try:
        a = np.asarray(x)
    except (ValueError, TypeError):
        raise _malformed(path, "a rectangular numeric array", x) from None
    if a.size and a.dtype.kind not in "iuf":
        raise _malformed(path, "a numeric array (numbers only, no strings, booleans or objects)", x)
    a = a.astype(float) if a.size else np.zeros(a.shape)
    if not np.isfinite(a).all():
        raise _malformed(path, "an array of finite numbers", x)
    want = tuple(shape)
    if a.ndim == len(want) and all(w is None or w == s for w, s in zip(want, a.shape)):
        return a
    if a.size == 0 and None not in want and math.prod(want) == 0:
        return a.reshape(want)
    exp = "(" + ", ".join("any" if w is None else str(w) for w in want) + ")"
    raise CertificateError(f"malformed certificate: {path} has shape {a.shape}, expected {exp}; re-issue the "
                           f"certificate with `studio certify`")


def _box(x, path) -> dict:
    d = _mapping(x, path)
    names = [_str(v, f"{path}.names[{i}]") for i, v in enumerate(_list(_field(d, "names", path), f"{path}.names"))]
    k = len(names)
    lo = _array(_field(d, "lo", path), f"{path}.lo", (k,))
    hi = _array(_field(d, "hi", path), f"{path}.hi", (k,))
    nom = _array(_field(d, "nominal", path), f"{path}.nominal", (k,))
    fixed = {str(kk): _number(v, f"{path}.fixed.{kk}")
             for kk, v in _mapping(d.get("fixed", {}), f"{path}.fixed").items()}
    if len(set(names)) != k:
        raise CertificateError(f"malformed certificate: {path}.names repeats a name ({names})")
    if (lo > hi).any() or (nom < lo - 1e-12 * np.abs(lo)).any() or (nom > hi + 1e-12 * np.abs(hi)).any():
        raise CertificateError(f"malformed certificate: {path} needs lo <= nominal <= hi, found lo = {lo.tolist()}, "
                               f"nominal = {nom.tolist()}, hi = {hi.tolist()}")
    return {"names": tuple(names), "lo": lo, "hi": hi, "nominal": nom, "fixed": fixed}


def _box_dict(b: Mapping) -> dict:
    return {"names": list(b["names"]), "lo": np.asarray(b["lo"], float).tolist(),
            "hi": np.asarray(b["hi"], float).tolist(), "nominal": np.asarray(b["nominal"], float).tolist(),
            "fixed": dict(b.get("fixed", {}))}


@dataclass(frozen=True)
class _Controller:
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


def _controller(x, path) -> _Controller:
    d = _mapping(x, path)
    Dk = _array(_field(d, "Dk", path), f"{path}.Dk", (None, None))
    m, p = Dk.shape
    if m == 0 or p == 0:
        raise _malformed(f"{path}.Dk", "a non-empty (m, p) matrix", d["Dk"])
    ak = _field(d, "Ak", path)
    nc = len(ak) if isinstance(ak, list) and ak and isinstance(ak[0], list) else 0
    Ak = _array(ak, f"{path}.Ak", (nc, nc))
    Bk = _array(_field(d, "Bk", path), f"{path}.Bk", (nc, p))
    Ck = _array(_field(d, "Ck", path), f"{path}.Ck", (m, nc))
    S = _array(_field(d, "S", path), f"{path}.S", (None, None))
    Phi = _array(_field(d, "Phi", path), f"{path}.Phi", (None, None))
    L = None if d.get("L") is None else _array(d["L"], f"{path}.L", (None, None))
    return _Controller(Ak, Bk, Ck, Dk, S, Phi, L, d)


@dataclass(frozen=True)
class _Proof:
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
    monomials: np.ndarray | None = None

    @property
    def deflated(self) -> bool:
        return self.V0.shape[1] > 0


def _proof(x, i, path, ctrl: _Controller) -> _Proof:
    d = _mapping(x, path)
    method = _str(_field(d, "method", path), f"{path}.method")
    if method not in ("qs", "pdlf"):
        raise _malformed(f"{path}.method", "'qs' or 'pdlf'", method)
    gamma = _number(_field(d, "gamma", path), f"{path}.gamma", positive=True)
    rate = _number(_field(d, "rate", path), f"{path}.rate", positive=True)
    box = _box(_field(d, "box", path), f"{path}.box")
    lp = f"{path}.lift"
    lift = _mapping(_field(d, "lift", path), lp)
    n, m, p = (_int(_field(lift, k, lp), f"{lp}.{k}", minimum=1) for k in ("n", "m", "p"))
    if (m, p) != ctrl.Dk.shape:
        raise CertificateError(f"malformed certificate: {lp} has m = {m} inputs and p = {p} outputs, the controller's "
                               f"Dk is {ctrl.Dk.shape}")
    Ts = _number(_field(lift, "Ts", lp), f"{lp}.Ts", positive=True)
    basis = tuple(_str(v, f"{lp}.basis[{j}]") for j, v in enumerate(_list(_field(lift, "basis", lp), f"{lp}.basis")))
    r, q = len(basis), n + m
    phi_box = _box(_field(lift, "phi_box", lp), f"{lp}.phi_box")
    if phi_box["names"] != basis:
        raise CertificateError(f"malformed certificate: {lp}.phi_box.names {list(phi_box['names'])} are not the lift "
                               f"basis {list(basis)}")
    monomials = None
    if lift.get("monomials") is not None:  # multi-affine lift: 0/1 exponents of its terms in the r coordinates
        monomials = _array(lift["monomials"], f"{lp}.monomials", (None, r))
        if not np.isin(monomials, (0.0, 1.0)).all():
            raise _malformed(f"{lp}.monomials", "rows of 0/1 exponents", lift["monomials"])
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
                raise _malformed(f"{lp}.coefficients[{a}][{b}]", "an exact fraction such as '-3/40'", s) from None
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
    return _Proof(i, path, gamma, rate, method, box, basis, phi_box, X0, Xk, C0, Ck, coefficients, n, m, p, Ts,
                  lift_proof, counts, nodes, cells, remainder_kind, entries, T, V, R, V0, matrices, closed_loop, P, G,
                  ell, lam, str(status), monomials)


@dataclass(frozen=True)
class _Entry:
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
    controller: _Controller
    designs: Mapping
    summary: Mapping | None
    raw: Mapping


def _physical(x, path, names) -> dict | None:
    if x is None:
        return None
    d = _mapping(x, path)
    at = d.get("at")
    if at is not None:
        at = {str(k): _number(v, f"{path}.at.{k}") for k, v in _mapping(at, f"{path}.at").items()}
        if set(at) != set(names):
            raise CertificateError(f"malformed certificate: {path}.at names {sorted(at)}, the box has {list(names)}")
    dropped = d.get("dropped_unit")
    return {"grid": _int(_field(d, "grid", path), f"{path}.grid", minimum=1),
            "max_spectral_radius": _number(_field(d, "max_spectral_radius", path), f"{path}.max_spectral_radius"),
            "at": at, "nominal_radius": _number(_field(d, "nominal_radius", path), f"{path}.nominal_radius"),
            "dropped_unit": None if dropped is None else _int(dropped, f"{path}.dropped_unit")}


def _entry(x, label, kind, path, box_names) -> _Entry:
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
            dp = f"{path}.designs.{name}"
            if name == "summary":
                summary = {str(k): _mapping(v, f"{dp}.{k}") for k, v in _mapping(e, dp).items()}
            elif isinstance(e, Mapping) and "controller" in e:
                designs[str(name)] = _entry(e, f"{label}/{name}", kind, dp, box_names)
            elif isinstance(e, Mapping) and "note" in e:
                designs[str(name)] = _str(e["note"], f"{dp}.note")
            else:
                raise _malformed(dp, "a design entry (with 'controller') or a note", e)
    return _Entry(
        label=label, kind=kind,
        method=_str(d.get("method"), f"{path}.method", optional=True),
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
class _Document:
    problem: str
    problem_file: str | None
    problem_hash: str | None
    ts: float
    box: dict
    entries: dict


def _document(cert: Mapping) -> _Document:
    if not isinstance(cert, Mapping):
        raise _malformed("the certificate", "a JSON object", cert)
    if cert.get("format") != FORMAT:
        raise CertificateError(f"the document is not a {FORMAT} certificate (format {cert.get('format')!r}); write "
                               f"one with `studio certify`")
    _str(_field(cert, "digest", "certificate"), "digest")
    box = _box(_field(cert, "box", "certificate"), "box")
    entries = {}
    for kind, e in _mapping(_field(cert, "controllers", "certificate"), "controllers").items():
        entries[str(kind)] = _entry(e, str(kind), str(kind), f"controllers.{kind}", box["names"])
    return _Document(
        problem=_str(_field(cert, "problem", "certificate"), "problem"),
        problem_file=_str(cert.get("problem_file"), "problem_file", optional=True),
        problem_hash=_str(cert.get("problem_hash"), "problem_hash", optional=True),
        ts=_number(_field(cert, "ts", "certificate"), "ts", positive=True), box=box, entries=entries,
    )


def validate(cert: Mapping) -> None:
    """Raise :class:`CertificateError` (naming the field) unless ``cert`` is a well-formed certificate.

    Well-formed: every field of the format present with its type, nesting and shape, every number finite.
    It says nothing about whether the claims hold (that is :func:`check`).
    """
    _document(cert)


# ------------------------------------------------------------------------------------------ helpers


def _close(a, b, rtol=MATRIX_RTOL) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.abs(b).max(initial=0.0)))
    return a.shape == b.shape and float(np.abs(a - b).max(initial=0.0)) <= rtol * scale


def _zoh(Ac, Bc, Ts):
    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Ac, Bc
    E = sla.expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def _loop(A, B, C, Ak, Bk, Ck, Dk):
    """The closed loop, written out here independently of studio.loop."""
    return np.block([[A + B @ Dk @ C, B @ Ck], [Bk @ C, Ak]])


def _structured_slack(method, A, rate, P, G, U, V, D, ell, lam):
    """``(λ_min(big), λ_min(side))`` of one node's multiplier LMIs (structured remainder, docs/methods.md §2.1-2.2).

    PDLF: ``[[M - Ū diag(ℓ) Ūᵀ, V̄ᵀ], [V̄, diag(λ)]]`` with ``M = [[ρP, AG], [GᵀAᵀ, ρ(G+Gᵀ-P)]]``,
    ``Ū = [U; 0]``, ``V̄ = [0, V G]`` and ``diag(ℓ) - D diag(λ) Dᵀ``; QS: ``[[M - V̄ᵀ diag(λ) V̄, Ū], [Ūᵀ,
    diag(ℓ)]]`` with ``M = [[ρP, AᵀP], [PA, ρP]]``, ``Ū = [0; P U]``, ``V̄ = [V, 0]`` and
    ``diag(λ) - Dᵀ diag(ℓ) D``. Written out here, independently of the solver side.
    """
    n = A.shape[0]
    nu, nv = D.shape
    if method == "pdlf":
        M = np.block([[rate * P, A @ G], [G.T @ A.T, rate * (G + G.T - P)]])
        Ub = np.vstack([U, np.zeros((n, nu))])
        Vb = np.hstack([np.zeros((nv, n)), V @ G])
        big = np.block([[M - Ub @ np.diag(ell) @ Ub.T, Vb.T], [Vb, np.diag(lam)]])
        side = np.diag(ell) - D @ np.diag(lam) @ D.T
    else:
        M = np.block([[rate * P, A.T @ P], [P @ A, rate * P]])
        Ub = np.vstack([np.zeros((n, nu)), P @ U])
        Vb = np.hstack([V, np.zeros((nv, n))])
        big = np.block([[M - Vb.T @ np.diag(lam) @ Vb, Ub], [Ub.T, np.diag(ell)]])
        side = np.diag(lam) - D.T @ np.diag(ell) @ D
    return float(np.linalg.eigvalsh(0.5 * (big + big.T))[0]), float(np.linalg.eigvalsh(0.5 * (side + side.T))[0])


def _scaled_box(box: Mapping, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` of the box scaled by γ about its nominal point (γ = 1: the box itself)."""
    if gamma == 1.0:
        return box["lo"], box["hi"]
    nom = box["nominal"]
    return nom + gamma * (box["lo"] - nom), nom + gamma * (box["hi"] - nom)


def _box_is_scaled(pbox: Mapping, box: Mapping, gamma: float) -> str | None:
    """None if ``pbox`` is ``box`` scaled by exactly ``gamma`` about the nominal point, else why not."""
    if pbox["names"] != box["names"] or not np.array_equal(pbox["nominal"], box["nominal"]) \
            or pbox["fixed"] != box["fixed"]:
        return "its parameter names, nominal point or fixed parameters are not the certificate box's"
    lo, hi = _scaled_box(box, gamma)
    tol = BOX_RTOL * np.maximum(np.abs(box["hi"] - box["lo"]), np.abs(box["nominal"]) * 1e-3)
    if (np.abs(pbox["lo"] - lo) > tol).any() or (np.abs(pbox["hi"] - hi) > tol).any():
        j = int(np.argmax(np.maximum(np.abs(pbox["lo"] - lo), np.abs(pbox["hi"] - hi)) / np.maximum(tol, 1e-300)))
        return (f"{box['names'][j]} spans [{pbox['lo'][j]:.10g}, {pbox['hi'][j]:.10g}] in the proof, the box scaled by "
                f"gamma = {gamma:.10g} spans [{lo[j]:.10g}, {hi[j]:.10g}]")
    return None


def _coefficient_matrices(coefficients, n, m, p, Ts):
    """``(X (1+r, q, q), C (1+r, p, n))`` of the lift from its exact coefficients (vec order as the lift)."""
    F = np.array([[float(Fraction(s)) for s in row] for row in coefficients], dtype=float)
    q = n + m
    X = np.zeros((F.shape[1], q, q))
    C = np.zeros((F.shape[1], p, n))
    for k in range(F.shape[1]):
        col = F[:, k]
        X[k, :n, :n] = col[: n * n].reshape(n, n, order="F")
        X[k, :n, n:] = col[n * n : n * n + n * m].reshape(n, m, order="F")
        C[k] = col[n * n + n * m :].reshape(p, n, order="F")
    return X * float(Ts), C


def _sig(x: float, digits: int, rounding: str) -> str:
    """``x`` to ``digits`` significant digits, rounded up (``ROUND_CEILING``) or down (``ROUND_FLOOR``)."""
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    d = Decimal(x)
    q = d.quantize(Decimal(1).scaleb(d.adjusted() - digits + 1), rounding=rounding)
    return format(q.normalize(), "f")


def _up(x: float, digits: int = 5) -> str:
    """An upper bound stated safely (decay rates): rounded up."""
    return _sig(x, digits, ROUND_CEILING)


def _down(x: float, digits: int = 4) -> str:
    """A lower bound stated safely (margins γ, radii of instability): rounded down."""
    return _sig(x, digits, ROUND_FLOOR)


def _point(at: Mapping) -> str:
    return ", ".join(f"{k} = {v:.6g}" for k, v in at.items())


# -------------------------------------------------------------------------------------------- proofs


def _check_proof(label, pr: _Proof, ctrl: _Controller, doc: _Document, fails, done, ref, ctx) -> bool:
    """Re-check one proof record; True if everything holds (failures appended otherwise)."""
    from . import cover as cv  # NumPy/SciPy/CasADi only; importing it never imports cvxpy

    i = pr.index
    nfail = len(fails)

    def fail(what, **kw):
        fails.append(Failure(label, i, what, **kw))

    n, m, Ts = pr.n, pr.m, pr.Ts
    Ak, Bk, Ckc, Dk = ctrl.Ak, ctrl.Bk, ctrl.Ck, ctrl.Dk
    nc = ctrl.nc
    # 0. the set the proof is about: the certificate's box scaled by the proof's gamma, sampled at ts
    why = _box_is_scaled(pr.box, doc.box, pr.gamma)
    if why is not None:
        fail(f"the proof's box is not the certificate's box scaled by its gamma = {pr.gamma:.10g} about the nominal "
             f"point: {why}")
    if Ts != doc.ts:
        fail(f"the proof's lift is sampled at Ts = {Ts:g} s, the certificate at ts = {doc.ts:g} s")
    if pr.rate > 1.0:
        fail(f"the proof is at rate {pr.rate:.8g} > 1, which proves no stability")
    X, C = _coefficient_matrices(pr.coefficients, n, m, pr.p, Ts)
    if not (_close(X[0], pr.X0) and _close(X[1:], pr.Xk) and _close(C[0], pr.C0) and _close(C[1:], pr.Ck)):
        fail("the lift matrices X0, Xk, C0, Ck are not those of its exact coefficients")
        return False
    if len(fails) > nfail:
        return False
    pbox = Box.from_dict(_box_dict(pr.phi_box))
    image = _phi_image(pr, cv)
    if image is None:
        done.append(f"{label}/{i}: the lift's ratios are not parseable expressions; the phi-box is compared with the "
                    f"problem's plant only")
    else:
        lo, hi = image
        if (lo < pbox.lo - 1e-9 * np.abs(pbox.lo)).any() or (hi > pbox.hi + 1e-9 * np.abs(pbox.hi)).any():
            j = int(np.argmax(np.maximum(pbox.lo - lo, hi - pbox.hi)))
            fail(f"the phi-box does not contain the image of the proof's box: the ratio {pr.basis[j]} ranges over "
                 f"[{lo[j]:.8g}, {hi[j]:.8g}] on the box, the phi-box only over [{pbox.lo[j]:.8g}, {pbox.hi[j]:.8g}]")
            return False
        done.append(f"{label}/{i}: the phi-box contains the interval image of the proof's box under the lift's ratios")
    lift = cv.Lift(pr.basis, pbox, Box.from_dict(_box_dict(pr.box)), pr.X0, pr.Xk, pr.C0, pr.Ck,
                   pr.coefficients, n, m, pr.p, Ts, pr.lift_proof, pr.monomials)
    # 1. grid
    nodes, cells, clo, chi = grid_cells(pbox, pr.counts)
    if not _close(nodes, pr.nodes) or [list(c) for c in cells] != pr.cells:
        fail("the grid nodes/cells are not the grid of the stated phi-box and counts")
        return False
    done.append(f"{label}/{i}: grid of {len(nodes)} nodes and {len(cells)} cells over the phi-box")
    # 2. closed loop at the nodes, rebuilt
    fulls = []
    for a, ph in enumerate(nodes):
        Ac, Bc, Cn = lift.matrices(ph)
        Ad, Bd = _zoh(Ac, Bc, Ts)
        fulls.append(_loop(Ad, Bd, Cn, Ak, Bk, Ckc, Dk))
        if ctx is not None:
            Acl = ctx["closed_loop"](Ad, Bd, Cn, ctx["controller"])
            if not _close(Acl, fulls[-1]):
                fail("studio.loop.closed_loop_matrix disagrees with the certificate's loop", node=a, point=ph.tolist())
                return False
    fulls = np.array(fulls)
    if not _close(fulls, pr.closed_loop):
        fail("the stored closed-loop matrices are not those of the stored plant lift and controller")
        return False
    done.append(f"{label}/{i}: closed-loop matrices rebuilt at every node")
    # 3. transform and deflation
    T, V, R, V0 = pr.T, pr.V, pr.R, pr.V0
    if (T <= 0).any():
        fail("the scaling is not a positive vector of the closed-loop size")
        return False
    if not _close(V.T @ V, np.eye(V.shape[1])) or (
            V0.size and not _close(V.T @ V0, np.zeros((V.shape[1], V0.shape[1])))):
        fail("the deflation basis is not orthonormal and orthogonal to the removed direction")
        return False
    if V0.shape[1] and not _close(V0.T @ V0, np.eye(V0.shape[1])):
        fail(f"the {V0.shape[1]} removed directions are not orthonormal (a direction repeated or not independent)")
        return False
    if V.shape[1] + V0.shape[1] != n + nc:
        fail(f"the deflation basis ({V.shape[1]} columns) and the removed directions ({V0.shape[1]}) do not span "
             f"the closed-loop state ({n + nc})")
        return False
    if abs(np.linalg.det(R)) < 1e-300 or not np.isfinite(np.linalg.cond(R)) or np.linalg.cond(R) > 1e12:
        fail("the Lyapunov transform R is singular or too badly conditioned to be inverted")
        return False
    scaled = T[None, :, None] * fulls / T[None, None, :]
    if V0.shape[1]:
        why = _check_deflation(label, pr, ctrl, lift, scaled, ref, done, cv)
        if why is not None:
            fail(why)
            return False
    mats = R[None] @ np.einsum("ji,njk,kl->nil", V, scaled, V) @ np.linalg.inv(R)[None]
    if not _close(mats, pr.matrices):
        fail("the certificate matrices are not R V⊥ᵀ T A_cl T⁻¹ V⊥ R⁻¹ of the rebuilt closed loop")
        return False
    # 4. entrywise remainder bound
    K = {"Ak": Ak, "Bk": Bk, "Ck": Ckc, "Dk": Dk}
    if pr.remainder_kind != "entrywise":
        fail("the proof has no entrywise remainder bound (format studio-certificate/2)")
        return False
    ent_re, _ = cv.entry_bounds(lift, clo, chi, K)
    ent = pr.entries
    if ent.shape != ent_re.shape or (ent < ent_re * (1 - 1e-9)).any():
        if ent.shape != ent_re.shape:
            fail(f"the stored remainder bounds have shape {ent.shape}, expected {ent_re.shape}")
        else:
            c, a_, b_ = np.unravel_index(int(np.argmax(ent_re - ent)), ent.shape)
            fail(f"the stored remainder bound of cell {c}, entry ({a_}, {b_}) is smaller than the bound "
                 f"recomputed ({ent_re[c, a_, b_]:.3g})")
        return False
    done.append(f"{label}/{i}: entrywise remainder bound recomputed for all {len(cells)} cells (max {ent.max():.3g})")
    # 5. LMIs with the multipliers
    method, rate, P, G, ell, lam = pr.method, pr.rate, pr.P, pr.G, pr.ell, pr.lam
    if any(not _close(Pi, Pi.T, 1e-12) for Pi in P):
        fail("a Lyapunov matrix P is not symmetric")
        return False
    if (method == "qs" and len(P) != 1) or (method == "pdlf" and (len(P) != len(nodes) or G is None)):
        fail("the Lyapunov data do not match the method and the number of nodes")
        return False
    if ell.shape != (len(nodes), n) or lam.shape != (len(nodes), n + nc) or (ell < 0).any() or (lam < 0).any():
        fail("the multipliers are not non-negative arrays of shape (nodes, n) and (nodes, n + nc)")
        return False
    U, Vr = cv.remainder_maps(n, T, V, R)
    Dn = np.zeros((len(nodes), n, n + nc))
    for c, cell in enumerate(cells):
        Dn[list(cell)] = np.maximum(Dn[list(cell)], ent[c][None])
    worst = np.inf
    for a in range(len(nodes)):
        Pi = P[0] if method == "qs" else P[a]
        lo, side = _structured_slack(method, mats[a], rate, Pi, G, U, Vr, Dn[a], ell[a], lam[a])
        worst = min(worst, lo)
        if side < 0.0:
            fail(f"the multiplier side condition ({method}) does not hold: lambda_min = {side:.3g}",
                 node=a, point=nodes[a].tolist(), eigenvalue=side)
            return False
        if lo < CHECK_TOL:
            fail(f"LMI ({method}) at rate {rate:.8g} does not hold: lambda_min = {lo:.3g}",
                 node=a, point=nodes[a].tolist(), eigenvalue=lo)
            return False
    done.append(f"{label}/{i}: {len(nodes)} {method} multiplier LMIs hold at rate {rate:.8g} (min {worst:.3g})")
    if pr.status != "optimal":
        fail(f"the solver status {pr.status!r} was recorded as a proof (only 'optimal' counts)")
        return False
    # 6. lift against the problem file
    if ref is not None:
        try:
            lg = cv.affine_lift(ref.plant, Box.from_dict(_box_dict(ref.box)).scaled(pr.gamma), Ts)
        except (StudioError, ValueError, RuntimeError) as exc:
            fail(f"the lift of the problem's plant over the box scaled by gamma = {pr.gamma:.6g} cannot be "
                 f"derived: {exc}")
            return False
        if (tuple(lg.basis) != lift.basis or not _close(lg.X0, pr.X0) or not _close(lg.Xk, pr.Xk)
                or not _close(lg.C0, pr.C0) or not _close(lg.Ck, pr.Ck)
                or [list(r) for r in lg.coefficients] != pr.coefficients
                or (lg.monomials is None) != (pr.monomials is None)
                or (lg.monomials is not None and not np.array_equal(lg.monomials, pr.monomials))
                or (lg.box.lo < pbox.lo - 1e-9 * np.abs(pbox.lo)).any()
                or (lg.box.hi > pbox.hi + 1e-9 * np.abs(pbox.hi)).any()):
            fail(f"the stored lift or phi-box is not that of the problem's plant over its box scaled by gamma = "
                 f"{pr.gamma:.6g} (re-derived from the problem file)")
            return False
        done.append(f"{label}/{i}: lift re-derived from the problem file (exact identity) and its phi-box contains "
                    f"the box scaled by gamma = {pr.gamma:.6g}")
    return len(fails) == nfail


def _phi_function(pr: _Proof):
    """The lift's ratios φ (its basis, parsed as expressions) as a CasADi function of the proof's box parameters.

    None when a ratio is not an expression :func:`studio.plant.parse_expression` reads, or holds a number
    that is not an integer (CasADi prints constants to 6 digits, so such a name is not the exact ratio).
    Only the names are used: that the ratios are the plant's is shown against the problem file (step 6 of
    the module docstring).
    """
    import ast

    import casadi as ca

    from .errors import ExpressionError
    from .plant import parse_expression

    syms = {nm: ca.SX.sym(nm) for nm in pr.box["names"]}
    known = {**{k: ca.SX(v) for k, v in pr.box["fixed"].items()}, **syms}
    try:
        if any(len(b) > 2000 for b in pr.basis):
            return None
        for b in pr.basis:
            for node in ast.walk(ast.parse(b.strip(), mode="eval")):
                if isinstance(node, ast.Constant) and not (isinstance(node.value, int | float)
                                                           and float(node.value).is_integer()):
                    return None
        exprs = [parse_expression(b, known, where="lift basis") for b in pr.basis]
        th = ca.vertcat(*syms.values()) if syms else ca.SX(0, 1)
        return ca.Function("phi", [th], [ca.densify(ca.vertcat(*exprs)) if exprs else ca.SX(0, 1)])
    except (ExpressionError, StudioError, SyntaxError, ValueError, RecursionError, RuntimeError):
        return None


def _phi_image(pr: _Proof, cv) -> tuple[np.ndarray, np.ndarray] | None:
    """Interval enclosure of the lift's ratios φ (:func:`_phi_function`) over the proof's box, or None."""
    if not pr.basis:
        return np.zeros(0), np.zeros(0)
    fun = _phi_function(pr)
    if fun is None:
        return None
    try:
        lo, hi = interval_eval(fun, pr.box["lo"][None], pr.box["hi"][None])
    except (StudioError, ValueError, RecursionError, RuntimeError):
        return None
    return lo[0], hi[0]


def _deflated_directions(pr: _Proof, ctrl: _Controller, cv) -> tuple[list | None, str, bool]:
    """The rational basis of the plant parts of the proof's deflated directions (:func:`studio.cover._directions`,
    re-derived from ``V0`` and the scaling), why there is none, and whether they are one per drive."""
    P = pr.V0 / pr.T[:, None]
    n = pr.n
    if np.linalg.svd(P[:n], compute_uv=False).min(initial=np.inf) < 1e-9 * np.linalg.norm(P):
        return None, "a deflated direction has no plant part", False
    parts = np.vstack([P[:n], ctrl.Ck @ P[n:] + ctrl.Dk @ (pr.C0 @ P[:n])])
    return cv._rational_basis(parts, pr.m)


def _physical_loops(pr: _Proof, ctrl: _Controller, lift, ref, cv) -> tuple[np.ndarray | None, str]:
    """Closed loops (scaled by T) at the physical points of the proof's box (:func:`studio.cover._physical_points`):
    from the problem's plant when it is given, else from the stored lift at the ratios of the parsed basis."""
    box = Box.from_dict(_box_dict(pr.box))
    pts = cv._physical_points(box)
    fun = None
    if ref is None:
        fun = _phi_function(pr)
        if fun is None:
            return None, ("the deflated directions are proven on the physical box, whose points the stored lift "
                          "reaches only through its ratios, and these are not parseable expressions; check the "
                          "certificate against its problem file")
    mats = []
    for th in pts:
        if ref is None:
            Ac, Bc, C = lift.matrices(np.asarray(fun(th), dtype=float).reshape(-1))
        else:
            Ac, Bc, C = ref.plant.matrices(box.params(th))
        Ad, Bd = _zoh(Ac, Bc, pr.Ts)
        mats.append(_loop(Ad, Bd, C, ctrl.Ak, ctrl.Bk, ctrl.Ck, ctrl.Dk))
    T = pr.T
    return T[None, :, None] * np.array(mats) / T[None, None, :], ""


def _check_deflation(label, pr: _Proof, ctrl: _Controller, lift, scaled, ref, done, cv) -> str | None:
    """Re-derive the exact argument for each of the k deflated directions (cover.py, step 4); None if it holds.

    Either each direction is an eigenvector for 1 at every node and each vector of the rational basis of their
    plant parts is annihilated by every term of the exact lift (invariant on the whole φ-box), or each is an
    eigenvector at the physical points of the box and each basis vector satisfies the rational identity over
    the physical box (re-derived from the problem's plant; without it only the floating-point part is checked
    and the check says so).
    """
    V0, T = pr.V0, pr.T
    k = V0.shape[1]
    what = "direction" if k == 1 else f"{k} directions"
    tol = 1e-9 * max(1.0, float(np.abs(scaled).max()))
    res = [max(float(np.linalg.norm(M @ V0[:, j] - V0[:, j])) for M in scaled) for j in range(k)]
    bad_lift = None
    if max(res) <= tol:
        ok, bad_lift = cv._prove_invariance(lift, V0[:, 0] / T if k == 1 else V0 / T[:, None], ctrl.Ak, ctrl.Ck,
                                            ctrl.Dk)
        if ok:
            done.append(f"{label}/{pr.index}: {'z = 1 direction' if k == 1 else f'{k} z = 1 directions'} "
                        f"invariant on the whole box (exact lift argument re-run"
                        f"{'' if k == 1 else ' for each'})")
            return None
    else:
        j = int(np.argmax(res))
        bad_lift = (f"deflated direction {j} is not an eigenvector for z = 1 at the nodes (residual {res[j]:.2e})"
                    if k > 1 else f"the deflated direction is not an eigenvector for z = 1 at the nodes (residual "
                                  f"{res[j]:.2e})")
    # the physical box
    phys, why = _physical_loops(pr, ctrl, lift, ref, cv)
    if phys is None:
        return f"the invariance of the deflated {what} is not proven on the phi-box ({bad_lift}); {why}"
    tol = 1e-9 * max(1.0, float(np.abs(phys).max()))
    res = [max(float(np.linalg.norm(M @ V0[:, j] - V0[:, j])) for M in phys) for j in range(k)]
    if max(res) > tol:
        j = int(np.argmax(res))
        return (f"the deflated {'direction' if k == 1 else f'direction {j}'} is not an eigenvector for z = 1, "
                f"neither at the nodes ({bad_lift}) nor at the physical points of the box (residual {res[j]:.2e})")
    if ref is None:
        verb = "is a z = 1 eigenvector" if k == 1 else "are z = 1 eigenvectors"
        done.append(f"{label}/{pr.index}: the deflated {what} {verb} at the {len(phys)} physical points of the box "
                    f"(floating point); the exact argument over the box needs the problem's plant and was not re-run "
                    f"(--no-rebuild)")
        return None
    box = Box.from_dict(_box_dict(pr.box))
    W, results, why, _ = cv._prove_invariance_on_box(ref.plant, box, lift, V0[:, 0] / T if k == 1 else
                                                     V0 / T[:, None], ctrl.Ak, ctrl.Ck, ctrl.Dk)
    if W is None:
        return f"the invariance of the deflated {what} over the box is not proven: {why}"
    for j, (ok, detail) in enumerate(results):
        if not ok:
            return (f"the invariance of the deflated {'direction' if k == 1 else f'direction {j}'} over the box is "
                    f"not proven: not on the phi-box ({bad_lift}), and not on the physical box: {detail}")
    done.append(f"{label}/{pr.index}: {'z = 1 direction' if k == 1 else f'{k} z = 1 directions'} invariant on the "
                f"physical box (rational identity re-run on the problem's plant{'' if k == 1 else ' for each'})")
    return None


def _rebuild_context(doc: _Document, kind, ctrl: _Controller):
    from .loop import closed_loop_matrix
    from .smc import Controller

    K = Controller(kind=kind, Ak=ctrl.Ak, Bk=ctrl.Bk, Ck=ctrl.Ck, Dk=ctrl.Dk, Ts=doc.ts, S=ctrl.S, Phi=ctrl.Phi)
    return {"closed_loop": closed_loop_matrix, "controller": K}


# ----------------------------------------------------------------------------------------- headline


def _spectral_radius(plant, params, ts, ctrl: _Controller, *, drop_unit: int) -> float:
    """Spectral radius of the closed loop at one parameter point, without its ``drop_unit`` eigenvalues nearest
    to 1 (each only if within 1e-9 of 1: one per deflated z = 1 direction)."""
    Ac, Bc, C = plant.matrices(params)
    Ad, Bd = _zoh(Ac, Bc, ts)
    lam = drop_unit_eigenvalues(np.linalg.eigvals(_loop(Ad, Bd, C, ctrl.Ak, ctrl.Bk, ctrl.Ck, ctrl.Dk)), drop_unit)
    return float(abs(lam).max()) if lam.size else 0.0


def drop_unit_eigenvalues(lam: np.ndarray, count: int, *, tol: float = UNIT_TOL) -> np.ndarray:
    """``lam`` without its ``count`` eigenvalues nearest to 1, each removed only if within ``tol`` of 1 (the
    proven invariant z = 1 directions: the spectrum is {1 (count times)} ∪ λ(Ã))."""
    lam = np.asarray(lam)
    for _ in range(int(count)):
        if not lam.size:
            break
        j = int(np.argmin(abs(lam - 1.0)))
        if abs(lam[j] - 1.0) >= tol:
            break
        lam = np.delete(lam, j)
    return lam


def _dropped_unit(e: _Entry) -> int:
    """How many unit eigenvalues the entry's physical radii leave out (older certificates: one per stated mode)."""
    ph = e.physical
    if ph is not None and ph.get("dropped_unit") is not None:
        return ph["dropped_unit"]
    return 1 if e.unit_circle_mode is not None else 0


def _check_physical(e: _Entry, doc: _Document, ref: ProblemData, fail, done) -> None:
    """Recompute the stated physical spectral radii (box corners, nominal point) from the problem's plant."""
    ph = e.physical
    box = doc.box
    drop = _dropped_unit(e)
    k, d = ph["grid"], len(box["names"])
    if k**d > PHYSICAL_GRID_MAX:
        done.append(f"{e.label}: physical radii not recomputed ({k}^{d} points exceed {PHYSICAL_GRID_MAX})")
        return

    def radius(theta):
        return _spectral_radius(ref.plant, {**box["fixed"], **dict(zip(box["names"], map(float, theta)))}, doc.ts,
                                e.controller, drop_unit=drop)

    axes = [np.linspace(lo, hi, k) if hi > lo else np.array([lo]) for lo, hi in zip(box["lo"], box["hi"])]
    at = None if ph["at"] is None else np.array([ph["at"][nm] for nm in box["names"]])
    inside = at is None or not ((at < box["lo"]).any() or (at > box["hi"]).any())
    try:
        worst = max(radius(th) for th in itertools.product(*axes))
        nominal = radius(box["nominal"])
        r_at = radius(at) if at is not None and inside else None
    except (StudioError, ValueError) as exc:
        fail(f"the stated physical spectral radii cannot be recomputed on the problem's plant: {exc}")
        return
    stated = ph["max_spectral_radius"]
    if abs(worst - stated) > RADIUS_RTOL * max(1.0, abs(worst)):
        fail(f"the stated largest spectral radius on the {k}-point grid of the box, {stated:.8g}, is not the one "
             f"recomputed from the problem's plant ({worst:.8g})")
    if abs(nominal - ph["nominal_radius"]) > RADIUS_RTOL * max(1.0, abs(nominal)):
        fail(f"the stated spectral radius at the nominal point, {ph['nominal_radius']:.8g}, is not the one recomputed "
             f"from the problem's plant ({nominal:.8g})")
    if not inside:
        fail(f"the stated worst point {_point(ph['at'])} is outside the box")
    elif r_at is not None and abs(r_at - stated) > RADIUS_RTOL * max(1.0, abs(r_at)):
        fail(f"the spectral radius at the stated worst point {_point(ph['at'])} is {r_at:.8g}, not the stated "
             f"{stated:.8g}")
    done.append(f"{e.label}: physical spectral radii recomputed from the problem's plant (grid {k}^{d}: "
                f"max {worst:.6g}; nominal {nominal:.6g})")


def _radius_words(rho: float) -> tuple[str, str]:
    """``(word, radius)``: "unstable" above 1, "not strictly stable" for a radius 1 (an eigenvalue on the unit
    circle, within :data:`UNIT_TOL`)."""
    if rho > 1.0 + UNIT_TOL:
        return "unstable", f"spectral radius {_down(rho, 5)}"
    return "not strictly stable", "spectral radius 1 (eigenvalue on the unit circle)"


def _why_not_whole(e: _Entry) -> str:
    """Why the entry holds nothing on the whole box, from the numbers it states."""
    ph = e.physical
    k = _dropped_unit(e)
    rel = ("" if e.unit_circle_mode is None else " (motion relative to the z = 1 line)" if k <= 1 else
           f" (motion relative to the invariant z = 1 subspace, {k} directions)")
    if ph is None:
        return e.why_no_rate or "no sound cover of the box"
    if reaches_unit_circle(ph["nominal_radius"]):
        word, radius = _radius_words(ph["nominal_radius"])
        return f"{word} already at the nominal point: {radius}{rel}"
    if reaches_unit_circle(ph["max_spectral_radius"]) and ph["at"] is not None:
        word, radius = _radius_words(ph["max_spectral_radius"])
        return f"{word} at {_point(ph['at'])}: {radius}{rel}"
    if e.node_radius is not None and reaches_unit_circle(e.node_radius):
        return (f"a node of the cover's phi-box, the interval hull of the box in the lifted ratios, has spectral "
                f"radius {_down(e.node_radius, 5)}{rel} but is no physical plant: the box corners reach only "
                f"{_up(ph['max_spectral_radius'])}")
    return "the LMI with the remainder bound is not feasible within the node budget"


def _gamma_text(e: _Entry) -> str:
    if e.gamma is None:
        return "parameter margin not searched"
    if e.gamma > 1.0:
        return f"parameter margin gamma >= {_down(e.gamma)}"
    return "parameter margin gamma >= 1 (no larger box certified)"


_TAIL_RELATIVE = ("for the motion relative to the invariant z = 1 line (no strict margin: the z = 1 mode is shared "
                  "by every plant of the box)")


def _tail_relative(scope: str | None) -> str:
    """The statement's words for a claim relative to the deflated z = 1 directions (``scope`` of the proofs)."""
    if scope is None or scope == SCOPE_RELATIVE:
        return _TAIL_RELATIVE
    return f"for {scope} (no strict margin: the z = 1 modes are shared by every plant of the box)"


def _statement(e: _Entry, status: str, scaled_deflated: bool, scope: str | None = None) -> str:
    if status == "strict":
        return (f"{e.label}: certified strictly stable on the whole box with decay <= {_up(e.rate)} per step; "
                f"{_gamma_text(e)}")
    if status == "relative":
        return (f"{e.label}: certified on the whole box {_tail_relative(scope)}, decay <= {_up(e.complement_rate)} "
                f"per step; {_gamma_text(e)}")
    if status == "stable":
        tail = f" {_tail_relative(scope)}" if scaled_deflated else ""
        return (f"{e.label}: certified stable on the whole box{tail}, without a decay margin below 1 "
                f"({_why_not_whole(e)}); {_gamma_text(e)}")
    if status == "scaled":
        tail = f" for {scope or SCOPE_RELATIVE}" if scaled_deflated else ""
        return (f"{e.label}: not certified on the box ({_why_not_whole(e)}); certified on the box scaled by "
                f"{_down(e.gamma)} about the nominal point{tail}")
    search = "no scaled box certified either" if "gamma_search" in e.raw else "parameter margin not searched"
    return f"{e.label}: not certified on the box ({_why_not_whole(e)}); {search}"


def _headline(e: _Entry, good: list, fails: list, done: list) -> tuple[str, bool, str | None]:
    """Re-derive the entry's claims from the proofs that hold; ``(status, deflated, relative scope or None)``."""
    from . import cover as cv

    n0 = len(fails)

    def fail(what):
        fails.append(Failure(e.label, None, what))

    whole = [p for p in good if p.gamma == 1.0]
    full = [p for p in whole if not p.deflated and p.rate < 1.0]
    rel = [p for p in whole if p.deflated and p.rate < 1.0]
    deflated = {p.deflated for p in e.proofs}
    if len(deflated) > 1:
        fail("some proofs deflate the z = 1 mode and others do not: the claims have no single scope")
    is_rel = deflated == {True}
    counts = {p.V0.shape[1] for p in e.proofs}
    if len(counts) > 1:
        fail(f"the proofs deflate different numbers of z = 1 directions ({sorted(counts)}): the claims have no "
             f"single scope")
    k = max(counts, default=0)
    scope_rel = None
    if is_rel:
        drives = {_deflated_directions(p, e.controller, cv)[2] for p in e.proofs}
        scope_rel = cv.relative_scope(k, per_drive=drives == {True})
    dropped = _dropped_unit(e)
    if (dropped > 0) != (e.unit_circle_mode is not None):
        fail(f"the physical spectral radii leave out {dropped} unit eigenvalue(s), which does not agree with the "
             f"stated unit_circle_mode ({'none' if e.unit_circle_mode is None else 'stated'})")
    elif e.proofs and is_rel and dropped != k:
        fail(f"the physical spectral radii leave out {dropped} unit eigenvalue(s), the proofs deflate {k} z = 1 "
             f"direction(s)")
    # strict and rate
    if e.strict and not full:
        fail("'strict' is true but no proof of the full state on the whole box (gamma = 1, nothing deflated) "
             "with rate < 1 holds")
    if not e.strict and full:
        fail(f"'strict' is false although proof {full[0].index} proves the full state on the whole box at rate "
             f"{full[0].rate:.8g}")
    for key, val, backing, what in (("rate", e.rate, full, "of the full state"),
                                    ("complement_rate", e.complement_rate, rel, "relative to the z = 1 line")):
        if val is not None:
            if val >= 1.0:
                fail(f"the stated {key} {val:.8g} is not < 1: no decay margin")
            elif not any(p.rate == val for p in backing):
                have = ", ".join(f"{p.rate:.8g} (proof {p.index})" for p in backing) or "none"
                fail(f"the stated {key} {val:.8g} is not the rate of any proof {what} on the whole box "
                     f"(gamma = 1) that holds; proven: {have}")
        elif backing:
            fail(f"no {key} is stated although proof {backing[0].index} proves rate {backing[0].rate:.8g} "
                 f"{what} on the whole box")
    if e.rate is not None and e.complement_rate is not None:
        fail("both a full-state rate and a complement rate are stated; a z = 1 mode is either deflated or not")
    # gamma
    gammas = [p.gamma for p in good]
    if e.gamma is not None:
        if not gammas:
            fail(f"the stated gamma {e.gamma:.10g} has no proof: no proof of this entry holds")
        elif e.gamma > max(gammas):
            best = max(good, key=lambda p: p.gamma)
            fail(f"the stated gamma {e.gamma:.10g} is not proven: the largest box proven is the box scaled by "
                 f"gamma = {best.gamma:.10g} (proof {best.index})")
        elif e.gamma < max(gammas):
            fail(f"the stated gamma {e.gamma:.10g} understates the proofs (gamma = {max(gammas):.10g} holds)")
    # scope and the unit-circle mode
    if e.proofs:
        want = scope_rel if is_rel else SCOPE_FULL
        if e.scope is not None and e.scope != want:
            fail(f"the stated scope {e.scope!r} is not the proofs' ({want!r})")
        if is_rel and not e.unit_circle_mode:
            fail("the proofs deflate a z = 1 mode but the entry states no unit_circle_mode")
        if not is_rel and e.unit_circle_mode:
            fail("the entry states a unit_circle_mode but no proof deflates one")
    elif e.scope is not None:
        allowed = ({SCOPE_FULL} if e.unit_circle_mode is None else
                   {cv.relative_scope(max(dropped, 1), per_drive=pd) for pd in (False, True)})
        if e.scope not in allowed:
            fail(f"the stated scope {e.scope!r} does not agree with the stated unit_circle_mode")
    # 'no certificate' must be consistent
    if not whole and not e.why_no_rate:
        fail("nothing is proven on the whole box but the entry gives no why_no_rate")
    if full or rel:
        if e.why_no_rate:
            fail("a why_no_rate is given although a rate on the whole box is proven")
        if e.physical is not None and e.physical["max_spectral_radius"] >= 1.0:
            fail(f"the whole box is proven stable, yet the entry states spectral radius "
                 f"{e.physical['max_spectral_radius']:.6g} >= 1 at {e.physical['at']}")
    if e.method is not None and any(p.method != e.method for p in e.proofs):
        fail(f"the stated method {e.method!r} is not the method of every proof")
    if len(fails) > n0 or any(f.controller == e.label for f in fails):
        return "failed", is_rel, scope_rel
    done.append(f"{e.label}: strict, rate, complement_rate, gamma and scope re-derived from {len(good)} proof(s)")
    if full:
        return "strict", False, None
    if rel:
        return "relative", True, scope_rel
    if whole:
        return "stable", is_rel, scope_rel
    if good:
        return "scaled", is_rel, scope_rel
    return "none", is_rel, scope_rel


def _same_controller(c: _Controller, K) -> str | None:
    """None if the stored controller is ``K`` (the problem's design), else the largest difference."""
    worst, where = 0.0, ""
    for nm in ("Ak", "Bk", "Ck", "Dk", "S", "Phi", "L"):
        a = getattr(c, nm)
        b = getattr(K, nm, None)
        if (a is None) != (b is None):
            return f"{nm} is {'absent' if a is None else 'present'} in the certificate but not in the design"
        if a is None:
            continue
        b = np.asarray(b, dtype=float)
        if a.size == 0 and b.size == 0:
            continue
        if a.shape != b.shape:
            return f"{nm} has shape {a.shape} in the certificate, {b.shape} in the design"
        diff = float(np.abs(a - b).max()) / max(1.0, float(np.abs(b).max()))
        if diff > worst:
            worst, where = diff, nm
    if worst > CONTROLLER_RTOL:
        return f"{where} differs by {worst:.3g} (relative)"
    return None


def _check_entry(doc: _Document, e: _Entry, fails, done, laws, ref, *, design_of_problem=None):
    def fail(what):
        fails.append(Failure(e.label, None, what))

    ctx = _rebuild_context(doc, e.kind, e.controller) if ref is not None else None
    good = []
    for pr in e.proofs:
        try:
            ok = _check_proof(e.label, pr, e.controller, doc, fails, done, ref, ctx)
        except StudioError as exc:
            if isinstance(exc, CertificateError):
                raise
            raise CertificateError(f"malformed certificate: {pr.path} cannot be re-checked: {exc}") from None
        except (ValueError, TypeError, IndexError, KeyError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise CertificateError(f"malformed certificate: {pr.path} cannot be re-checked "
                                   f"({type(exc).__name__}: {exc}); re-issue it with `studio certify`") from None
        if ok:
            good.append(pr)
    if ref is not None and ref.rebuild is not None:
        c = e.controller
        try:
            K = ref.rebuild(e.kind, c.S, c.Phi, c.L, c.Ak)
        except (StudioError, ValueError, IndexError, np.linalg.LinAlgError) as exc:
            K, why = None, f"{type(exc).__name__}: {exc}" if not isinstance(exc, StudioError) else str(exc)
        diff = _same_controller(c, K) if K is not None else f"it cannot be built from the stored S, Phi, L ({why})"
        if diff is not None:
            fail(f"the certified controller is not the problem's law {e.kind} with the certificate's surface S, "
                 f"Phi and L ({diff}): the certificate is about another controller")
        else:
            done.append(f"{e.label}: the certified controller is the problem's law {e.kind} built from the problem's "
                        f"model and the certificate's S, Phi, L (the certified design of studio run; its choice over "
                        f"the box by synthesis and simulation is not re-run here)")
    elif design_of_problem is not None:
        diff = _same_controller(e.controller, design_of_problem)
        if diff is not None:
            fail(f"the certified controller is not the problem's design of {e.kind} ({diff}): the certificate is "
                 f"about another controller")
        else:
            done.append(f"{e.label}: the certified controller is the problem's design, re-computed from the "
                        f"problem file")
    if ref is not None and e.physical is not None:
        _check_physical(e, doc, ref, fail, done)
    status, defl, scope = _headline(e, good, fails, done)
    statement = _statement(e, status, defl, scope) if status != "failed" else (
        f"{e.label}: NOT VERIFIED: " + "; ".join(f.what for f in fails if f.controller == e.label)[:400])
    laws.append(LawResult(e.label, status, statement, e.rate, e.complement_rate, e.gamma))
    # compared designs (studio certify --synthesize)
    for name, d in e.designs.items():
        if isinstance(d, _Entry):
            if name == "pole_placement":
                diff = _same_controller(d.controller, e.controller)
                if diff is not None:
                    fails.append(Failure(d.label, None, f"the pole-placement design is not the entry's controller "
                                                        f"({diff})"))
            _check_entry(doc, d, fails, done, laws, ref)
    if e.summary is not None:
        for name, row in e.summary.items():
            d = e.designs.get(name)
            if not isinstance(d, _Entry):
                fails.append(Failure(e.label, None, f"the design summary lists {name!r}, which is no design entry"))
                continue
            for key in ("strict", "rate", "complement_rate", "gamma", "S", "Phi", "L"):
                src = d.controller.raw if key in ("S", "Phi", "L") else d.raw
                have = src.get(key)
                if row.get(key) != have:
                    fails.append(Failure(d.label, None, f"the design summary states {key} = {row.get(key)!r}, the "
                                                        f"design entry {have!r}"))


# ------------------------------------------------------------------------------------------- check


def _same_file(a, b) -> bool:
    try:
        return a is not None and b is not None and Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


def _check_problem(doc: _Document, ref: ProblemData, fails, done) -> None:
    def fail(what):
        fails.append(Failure("certificate", None, what))

    if doc.problem_hash != ref.file_hash:
        if _same_file(doc.problem_file, ref.file) or (doc.problem == ref.name and doc.problem_file is None):
            fail(f"stale: the problem file {ref.file} changed since the certificate was issued (hash "
                 f"{str(doc.problem_hash)[:12]}... in the certificate, {ref.file_hash[:12]}... now); re-run "
                 f"`studio certify` on it")
        else:
            fail(f"foreign: the certificate was issued for the problem {doc.problem!r} ({doc.problem_file}, hash "
                 f"{str(doc.problem_hash)[:12]}...), not for {ref.name!r} ({ref.file}, hash {ref.file_hash[:12]}...)")
    else:
        done.append(f"problem file {ref.file}: hash {ref.file_hash[:12]}... matches the certificate")
    if doc.problem != ref.name:
        fail(f"the certificate names the problem {doc.problem!r}, the problem file is {ref.name!r}")
    if doc.ts != float(ref.ts):
        fail(f"the certificate's sampling time {doc.ts:g} s is not the problem's {float(ref.ts):g} s")
    pb = _box(ref.box, "the problem's box")
    if pb["names"] != doc.box["names"] or pb["fixed"] != doc.box["fixed"] or not all(
            np.array_equal(pb[k], doc.box[k]) for k in ("lo", "hi", "nominal")):
        fail(f"the certificate's box {_box_dict(doc.box)} is not the problem's box {_box_dict(pb)}")
    else:
        done.append("the certificate's box is the problem's [parameters.box] (names, bounds, nominal, fixed values)")
    extra = [k for k in doc.entries if k not in ref.controllers]
    if extra:
        fail(f"the certificate certifies {extra}, which the problem does not design (it designs "
             f"{list(ref.controllers)})")


def _count(laws) -> str:
    names = {"strict": "certified strictly", "relative": "relative to z = 1",
             "stable": "stable on the whole box without a rate margin", "scaled": "only on a scaled box",
             "none": "not certified"}
    parts = []
    for st, text in names.items():
        k = sum(1 for law in laws if law.status == st)
        if k:
            parts.append(f"{k} {text}")
    if parts:
        parts[0] = parts[0].replace(" ", " law " if parts[0].split()[0] == "1" else " laws ", 1)
    return ", ".join(parts)


def _verdict(doc, laws, fails, ref, problem_unavailable) -> str:
    top = [law for law in laws if "/" not in law.label]
    designs = len(laws) - len(top)
    kinds = ", ".join(law.label for law in top)
    what = f"{len(top)} law{'s' if len(top) != 1 else ''} ({kinds})"
    if designs:
        what += f" and {designs} compared design{'s' if designs != 1 else ''}"
    if fails:
        head = f"INVALID: {len(fails)} failure{'s' if len(fails) != 1 else ''}"
        if problem_unavailable is not None:
            return (f"{head}; {problem_unavailable}; only the stored data could be checked, and no claim may be "
                    f"relied on")
        if ref is None:
            return (f"{head} in the stored data (the plant was NOT re-derived from the problem file); no claim of this "
                    f"certificate may be relied on")
        return f"{head} against the problem file {ref.file}; no claim of this certificate may be relied on"
    counts = _count(top)
    if ref is None:
        return (f"VALID for the stored data only: every claim of {what} re-derived from the proofs the certificate "
                f"holds; the plant was NOT re-derived from the problem file (--no-rebuild), so the verdict is about "
                f"the stored data only, not about the problem; {counts}")
    missing = [k for k in ref.controllers if k not in doc.entries]
    tail = f"; the problem also designs {', '.join(missing)}, which this certificate does not cover" if missing else ""
    return (f"VALID: every claim of {what} re-derived from the proofs and the problem file {ref.file} (hash matches; "
            f"plant lift, closed loop, box and controllers rebuilt from it); {counts}{tail}")


def check(cert, *, problem: ProblemData | None = None, problem_unavailable: str | None = None) -> CheckResult:
    """Re-verify a certificate without any solver (module docstring).

    Parameters
    ----------
    cert : dict, Certificate or path
    problem : ProblemData, optional
        The problem the certificate names, derived from its problem file by :func:`studio.pipeline.check`.
        Given, the plant lift, the closed loop (through ``studio.loop.closed_loop_matrix``), the box, the
        sampling time, the controllers and the physical spectral radii are re-derived from it. Without it
        only the stored data are checked, and the verdict says so.
    problem_unavailable : str, optional
        Why the problem could not be used (missing, unreadable problem file): the check then fails with
        this reason, after checking the stored data.

    Returns
    -------
    CheckResult
        ``valid`` False with the failures (controller, proof, node, φ point, eigenvalue) otherwise.

    Raises
    ------
    CertificateError
        The certificate is malformed (wrong type, nesting or shape, a non-finite number), or unreadable.
    """
    if isinstance(cert, Certificate):
        cert = dict(cert.data)
    elif not isinstance(cert, Mapping):
        cert = load(cert)
    doc = _document(cert)
    fails: list[Failure] = []
    done: list[str] = []
    laws: list[LawResult] = []
    if problem_unavailable is not None:
        fails.append(Failure("certificate", None, problem_unavailable))
    if cert.get("digest") != digest(cert):
        fails.append(Failure("certificate", None, "content digest mismatch: the certificate was edited after it was "
                                                  "issued (the digest detects accidental edits only)"))
    if problem is not None:
        _check_problem(doc, problem, fails, done)
    if not doc.entries:
        fails.append(Failure("certificate", None, "the certificate certifies no controller ('controllers' is empty)"
                             + (f"; the problem designs {list(problem.controllers)}" if problem is not None
                                and problem.controllers else "")))
    for kind, e in doc.entries.items():
        K = problem.controllers.get(kind) if problem is not None else None
        _check_entry(doc, e, fails, done, laws, problem, design_of_problem=K)
    verdict = _verdict(doc, laws, fails, problem, problem_unavailable)
    return CheckResult(valid=not fails, failures=tuple(fails), checked=tuple(done), rebuilt=problem is not None,
                       laws=tuple(laws), verdict=verdict, problem_file=problem.file if problem is not None else
                       doc.problem_file)
