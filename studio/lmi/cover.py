"""A sound polytopic cover of the sampled closed loop over a whole parameter box (methods.md §2.8).

No cvxpy here (NumPy, SciPy and CasADi only), so :mod:`studio.certificate` can re-run it.

Problem: ``A_d(θ) = e^{A_c(θ) Ts}`` is not affine in masses and stiffnesses, so stability at the box
vertices proves nothing in between. The argument used (stated in every certificate):

1. **Grid and cells.** The box is cut into ``Π(k_j - 1)`` cells by ``k_j`` nodes per parameter. In a cell
   with widths ``h_j``, the multilinear interpolant ``I f(θ) = Σ_i α_i(θ) f(θ_i)`` over its ``2^d``
   corners has weights ``α_i >= 0`` summing to one, and for any matrix function f (any norm)
   ``‖f(θ) - I f(θ)‖ <= Σ_j h_j²/8 · sup_cell ‖∂²f/∂θ_j²‖`` (tensor product of 1-D linear
   interpolation, each a convex combination with error ``h²/8 sup‖f''‖``).
2. **Plant remainder.** With ``X(θ) = Ts [[A_c, B_c], [0, 0]]`` and ``E = e^X`` (``E[:n] = [A_d, B_d]``),
   ``∂_j E = ∫₀¹ e^{sX} X_j e^{(1-s)X} ds`` and the second derivative is a sum of such integrals, so
   ``‖∂_jj E‖ <= e^{μ̄} (‖X_jj‖ + ‖X_j‖²)`` with ``μ̄`` an upper bound of the logarithmic norm
   ``μ₂(X) = λ_max((X + Xᵀ)/2)`` over the cell. ``sup ‖X_j‖``, ``sup ‖X_jj‖``, ``μ̄`` and
   ``sup ‖C_jj‖`` come from interval arithmetic (outward rounded) on the CasADi expressions of the plant
   and their symbolic derivatives, evaluated over each cell (:func:`interval_eval`). All norms are
   taken in scaled coordinates (a fixed diagonal similarity of states, input and controller states,
   chosen to make the bound small); stability is similarity invariant.
3. **Closed loop.** The loop of ``studio.loop.closed_loop_matrix`` is (checked at every node)
   ``A_cl = [[A + B Dk C, B Ck], [Bk C, Ak]] = [[[I 0] E W(C)], [Bk C, Ak]]``,
   ``W(C) = [[I, 0], [Dk C, Ck]]``: affine in E, affine in C, bilinear in (E, C). With ``Ē = Σ α_i E_i``,
   ``C̄ = Σ α_i C_i``, ``R_E = E - Ē``, ``R_C = C - C̄``:
   ``A_cl(θ) - Σ α_i A_cl(θ_i) = [[I 0](R_E W(C) + Ē [[0,0],[Dk R_C, 0]] - Σ α_i (E_i - Ē)(W_i - W̄))], [Bk R_C]]``,
   whose norm is at most ``δ_c = sqrt(top² + bottom²)`` with
   ``top = ρ_E ‖W‖̄ + max‖E_i‖ ‖Dk‖ ρ_C + diam(E) ‖Dk‖ diam(C)``, ``bottom = ‖Bk‖ ρ_C``.
   So every closed-loop matrix of the box lies in ``conv{A_cl(θ_i), i in cell} + δ_c``-ball for its cell,
   which is what :mod:`studio.lmi.analysis` certifies.
4. **Unit-circle modes** (optional deflation). If all node matrices share an eigenvector ``v`` for the
   eigenvalue 1 (e.g. the invariant zero z = 1 of velocity/acceleration outputs meeting an integrator of
   the controller), and the plant part of ``v`` satisfies ``A_c(θ) x₀ + B_c(θ) u₀ = 0``, ``C(θ) x₀ = 0``
   identically in θ (proven by :func:`rational_identity` in exact rational arithmetic), then
   ``e^{X(θ)} [x₀; u₀] = [x₀; u₀]`` for every θ, span(v) is invariant for the whole box, and the dynamics
   on the quotient are ``Ã(θ) = V⊥ᵀ A_cl(θ) V⊥`` (V⊥ an orthonormal basis of v⊥): the spectrum is
   ``{1} ∪ λ(Ã(θ))``. The cover is then built for ``Ã`` (the compression by V⊥ does not increase norms).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ..errors import DimensionError, ProblemError, StudioError

__all__ = [
    "Box",
    "Cover",
    "IntervalUnsupported",
    "grid_cells",
    "interval_eval",
    "rational_identity",
    "plant_derivative_function",
    "cell_enclosures",
    "loop_structure_residual",
    "cover_box",
    "ARGUMENT",
]

ARGUMENT = (
    "grid-interpolation cover: the box is cut into cells by a grid; in each cell every sampled "
    "closed-loop matrix equals a convex combination of the cell's corner matrices (multilinear weights) "
    "plus a remainder of spectral norm <= delta_cell, bounded by h_j^2/8 times interval-arithmetic bounds "
    "of the second parameter derivatives of expm(Ts [[Ac, Bc], [0, 0]]) (via ||d2 e^X|| <= e^mu (||X_jj|| + "
    "||X_j||^2), mu the logarithmic norm) and of C, composed through the closed-loop structure "
    "[[A + B Dk C, B Ck], [Bk C, Ak]]; the LMIs hold at every node with a margin larger than delta_cell "
    "times the norm of the slack (PDLF) or Lyapunov (QS) matrix, which proves every matrix of the box"
)


class IntervalUnsupported(StudioError, ValueError):
    """An expression uses an operation that the interval evaluator does not bound."""


def _ro(a) -> np.ndarray:
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out


# ----------------------------------------------------------------------------------------------- box


@dataclass(frozen=True)
class Box:
    """A parameter box ``lo <= θ <= hi`` around a nominal point (SI units, plant parameter order).

    Parameters outside the box (fixed ones) are not listed: give them in ``fixed``.
    """

    names: tuple
    lo: np.ndarray
    hi: np.ndarray
    nominal: np.ndarray
    fixed: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        lo, hi, nom = (np.asarray(v, dtype=float).reshape(-1) for v in (self.lo, self.hi, self.nominal))
        d = len(self.names)
        if not (lo.shape == hi.shape == nom.shape == (d,)):
            raise DimensionError(f"Box: names, lo, hi, nominal must all have {d} entries")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo > hi).any():
            raise ProblemError(f"Box: need finite lo <= hi, got lo={lo.tolist()}, hi={hi.tolist()}")
        if ((nom < lo - 1e-12 * abs(lo)) | (nom > hi + 1e-12 * abs(hi))).any():
            raise ProblemError(
                f"Box: the nominal point {nom.tolist()} is outside [lo, hi]; widen the box to contain it"
            )
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "lo", _ro(lo))
        object.__setattr__(self, "hi", _ro(hi))
        object.__setattr__(self, "nominal", _ro(nom))
        object.__setattr__(self, "fixed", {k: float(v) for k, v in dict(self.fixed).items()})

    @property
    def d(self) -> int:
        return len(self.names)

    @property
    def widths(self) -> np.ndarray:
        return self.hi - self.lo

    def scaled(self, gamma: float) -> "Box":
        """The box scaled by γ about the nominal point (γ = 1: itself; γ = 0: the nominal point)."""
        g = float(gamma)
        return Box(
            self.names,
            self.nominal + g * (self.lo - self.nominal),
            self.nominal + g * (self.hi - self.nominal),
            self.nominal,
            self.fixed,
        )

    def params(self, theta) -> dict:
        """A full parameter mapping (box parameters at θ, fixed ones at their values)."""
        out = dict(self.fixed)
        out.update({k: float(v) for k, v in zip(self.names, np.asarray(theta, dtype=float))})
        return out

    def to_dict(self) -> dict:
        return {
            "names": list(self.names),
            "lo": self.lo.tolist(),
            "hi": self.hi.tolist(),
            "nominal": self.nominal.tolist(),
            "fixed": dict(self.fixed),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> "Box":
        return cls(tuple(d["names"]), d["lo"], d["hi"], d["nominal"], d.get("fixed", {}))


def grid_cells(box: Box, counts: Sequence[int]):
    """Nodes of a tensor grid and its cells.

    Returns
    -------
    nodes : (N, d) array, N = Π counts (C order: last parameter fastest)
    cells : list of tuples of 2^d node indices (corners of each cell)
    cell_lo, cell_hi : (Nc, d) arrays
    """
    counts = [int(k) for k in counts]
    if len(counts) != box.d or min(counts, default=2) < 1:
        raise DimensionError(f"grid counts {counts} must give >= 1 node for each of the {box.d} parameters")
    axes = []
    for j, k in enumerate(counts):
        if box.widths[j] == 0 or k == 1:
            axes.append(np.array([box.lo[j]]) if box.widths[j] == 0 else np.array([box.lo[j], box.hi[j]]))
        else:
            axes.append(np.linspace(box.lo[j], box.hi[j], k))
    shape = tuple(len(a) for a in axes)
    nodes = np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, box.d)
    index = np.arange(nodes.shape[0]).reshape(shape)
    cells, lo, hi = [], [], []
    for start in itertools.product(*[range(max(s - 1, 1)) for s in shape]):
        corners = []
        for off in itertools.product(*[(0, 1) if s > 1 else (0,) for s in shape]):
            corners.append(int(index[tuple(a + b for a, b in zip(start, off))]))
        cells.append(tuple(corners))
        lo.append([axes[j][start[j]] for j in range(box.d)])
        hi.append([axes[j][start[j] + 1] if shape[j] > 1 else axes[j][0] for j in range(box.d)])
    return nodes, cells, np.array(lo), np.array(hi)


# ------------------------------------------------------------------------------- interval arithmetic


def _down(x):
    return np.nextafter(x, -np.inf)


def _up(x):
    return np.nextafter(x, np.inf)


def _imul(a, b, c, d):
    with np.errstate(invalid="ignore", over="ignore"):
        prods = np.stack([a * c, a * d, b * c, b * d])
    prods = np.where(np.isnan(prods), 0.0, prods)  # 0 * inf = 0 for interval end points
    return prods.min(axis=0), prods.max(axis=0)


def _iinv(c, d):
    bad = (c <= 0) & (d >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(bad, -np.inf, 1.0 / d)
        hi = np.where(bad, np.inf, 1.0 / c)
    return lo, hi


def _isq(a, b):
    lo = np.where(a >= 0, a * a, np.where(b <= 0, b * b, 0.0))
    hi = np.maximum(a * a, b * b)
    return lo, hi


def interval_eval(fun: ca.Function, lo: np.ndarray, hi: np.ndarray):
    """Outward-rounded interval enclosure of a CasADi SX function of one vector input over boxes.

    Parameters
    ----------
    fun : casadi.Function
        SX function with one input (d,) and one column-vector output (q,).
    lo, hi : (K, d) arrays
        K boxes, evaluated at once (vectorised over the boxes).

    Returns
    -------
    out_lo, out_hi : (K, q) arrays with ``out_lo <= f(θ) <= out_hi`` for every θ in each box.

    Raises
    ------
    IntervalUnsupported
        If the expression uses an operation other than ``+ - * /``, negation, squares, integer powers,
        ``sqrt``, ``exp``, ``log``, ``abs``.
    """
    if not fun.is_a("SXFunction"):
        raise IntervalUnsupported("interval_eval needs an SX function (built from casadi.SX expressions)")
    lo = np.atleast_2d(np.asarray(lo, dtype=float))
    hi = np.atleast_2d(np.asarray(hi, dtype=float))
    K = lo.shape[0]
    sp = fun.sparsity_out(0)
    q = sp.numel()
    rows = np.array(sp.row(), dtype=int) if sp.size2() == 1 else np.array(sp.find(), dtype=int)
    out_lo = np.zeros((K, q))
    out_hi = np.zeros((K, q))
    w: dict = {}
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        ins = fun.instruction_input(k)
        outs = fun.instruction_output(k)
        if op == ca.OP_CONST:
            c = fun.instruction_constant(k)
            w[outs[0]] = (np.full(K, c), np.full(K, c))
            continue
        if op == ca.OP_INPUT:
            w[outs[0]] = (lo[:, ins[1]].copy(), hi[:, ins[1]].copy())
            continue
        if op == ca.OP_OUTPUT:
            a, b = w[ins[0]]
            out_lo[:, rows[outs[1]]] = a
            out_hi[:, rows[outs[1]]] = b
            continue
        a, b = w[ins[0]]
        if op == ca.OP_ASSIGN:
            r = (a, b)
        elif op == ca.OP_ADD:
            c, d = w[ins[1]]
            r = (a + c, b + d)
        elif op == ca.OP_SUB:
            c, d = w[ins[1]]
            r = (a - d, b - c)
        elif op == ca.OP_MUL:
            c, d = w[ins[1]]
            r = _imul(a, b, c, d)
        elif op == ca.OP_DIV:
            c, d = w[ins[1]]
            r = _imul(a, b, *_iinv(c, d))
        elif op == ca.OP_NEG:
            r = (-b, -a)
        elif op == ca.OP_TWICE:
            r = (2 * a, 2 * b)
        elif op == ca.OP_SQ:
            r = _isq(a, b)
        elif op == ca.OP_INV:
            r = _iinv(a, b)
        elif op == ca.OP_SQRT:
            with np.errstate(invalid="ignore"):
                r = (np.where(a < 0, np.nan, np.sqrt(np.maximum(a, 0))), np.sqrt(np.maximum(b, 0)))
            if np.isnan(r[0]).any():
                raise IntervalUnsupported("sqrt of an interval reaching below zero")
        elif op == ca.OP_EXP:
            r = (np.exp(a), np.exp(b))
        elif op == ca.OP_LOG:
            with np.errstate(divide="ignore", invalid="ignore"):
                r = (np.where(a <= 0, -np.inf, np.log(np.maximum(a, 1e-300))), np.log(b))
        elif op == ca.OP_FABS:
            r = (np.where(a >= 0, a, np.where(b <= 0, -b, 0.0)), np.maximum(-a, b))
        elif op in (ca.OP_CONSTPOW, ca.OP_POW):
            c, d = w[ins[1]]
            e = float(c[0])
            if not (np.all(c == e) and np.all(d == e) and e == int(e)):
                raise IntervalUnsupported("powers are bounded only for constant integer exponents")
            e = int(e)
            base = (a, b) if e >= 0 else _iinv(a, b)
            e = abs(e)
            if e == 0:
                r = (np.ones(K), np.ones(K))
            elif e % 2 == 1:
                r = (base[0] ** e, base[1] ** e)
            else:
                sq = _isq(*base)
                r = (sq[0] ** (e // 2), sq[1] ** (e // 2))
        else:
            raise IntervalUnsupported(
                f"operation code {op} is not bounded by the interval evaluator (use + - * / ** sqrt exp log abs)"
            )
        w[outs[0]] = (_down(r[0]), _up(r[1]))
    return out_lo, out_hi


# ----------------------------------------------------------------------- exact rational identity test


def _degrees(fun: ca.Function, d: int):
    """Per-variable degree bounds (numerator, denominator) of each output of a rational SX function."""
    w: dict = {}
    sp = fun.sparsity_out(0)
    rows = np.array(sp.row(), dtype=int) if sp.size2() == 1 else np.array(sp.find(), dtype=int)
    out = {}
    zero = np.zeros(d, dtype=int)
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        ins = fun.instruction_input(k)
        outs = fun.instruction_output(k)
        if op == ca.OP_CONST:
            w[outs[0]] = (zero, zero)
            continue
        if op == ca.OP_INPUT:
            e = zero.copy()
            e[ins[1]] = 1
            w[outs[0]] = (e, zero)
            continue
        if op == ca.OP_OUTPUT:
            out[int(rows[outs[1]])] = w[ins[0]]
            continue
        na, da = w[ins[0]]
        if op in (ca.OP_ASSIGN, ca.OP_NEG, ca.OP_TWICE):
            r = (na, da)
        elif op in (ca.OP_ADD, ca.OP_SUB):
            nb, db = w[ins[1]]
            r = (np.maximum(na + db, nb + da), da + db)
        elif op == ca.OP_MUL:
            nb, db = w[ins[1]]
            r = (na + nb, da + db)
        elif op == ca.OP_DIV:
            nb, db = w[ins[1]]
            r = (na + db, da + nb)
        elif op == ca.OP_SQ:
            r = (2 * na, 2 * da)
        elif op == ca.OP_INV:
            r = (da, na)
        else:
            raise IntervalUnsupported(f"operation code {op} is not rational (identity test needs + - * /)")
        w[outs[0]] = r
    return out


def _frac_eval(fun: ca.Function, theta: Sequence[Fraction]) -> list:
    w: dict = {}
    sp = fun.sparsity_out(0)
    rows = np.array(sp.row(), dtype=int) if sp.size2() == 1 else np.array(sp.find(), dtype=int)
    out = [Fraction(0)] * sp.numel()
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        ins = fun.instruction_input(k)
        outs = fun.instruction_output(k)
        if op == ca.OP_CONST:
            w[outs[0]] = Fraction(fun.instruction_constant(k))
        elif op == ca.OP_INPUT:
            w[outs[0]] = theta[ins[1]]
        elif op == ca.OP_OUTPUT:
            out[int(rows[outs[1]])] = w[ins[0]]
        else:
            a = w[ins[0]]
            if op == ca.OP_ASSIGN:
                r = a
            elif op == ca.OP_ADD:
                r = a + w[ins[1]]
            elif op == ca.OP_SUB:
                r = a - w[ins[1]]
            elif op == ca.OP_MUL:
                r = a * w[ins[1]]
            elif op == ca.OP_DIV:
                r = a / w[ins[1]]
            elif op == ca.OP_NEG:
                r = -a
            elif op == ca.OP_TWICE:
                r = 2 * a
            elif op == ca.OP_SQ:
                r = a * a
            elif op == ca.OP_INV:
                r = 1 / a
            else:
                raise IntervalUnsupported(f"operation code {op} is not rational")
            w[outs[0]] = r
    return out


def rational_identity(fun: ca.Function, box: Box, *, max_points: int = 20000) -> tuple[bool, str]:
    """Prove ``fun(θ) ≡ 0`` for a rational SX function (exactly, not by sampling).

    Each output is a rational function ``N/D`` whose per-variable degrees are bounded by walking the
    expression graph. It is evaluated in exact rational arithmetic (:class:`fractions.Fraction`) on a
    product grid with ``deg_j(N) + 1`` points per variable inside the box; where no division by zero
    occurs, ``D ≠ 0`` there, so a zero value means ``N = 0``; a polynomial vanishing on such a grid is
    identically zero (the product-grid form of the Schwartz–Zippel lemma). Returns ``(proven, detail)``.
    """
    d = box.d
    try:
        degs = _degrees(fun, d)
    except IntervalUnsupported as exc:
        return False, f"not a rational expression ({exc})"
    nmax = np.zeros(d, dtype=int)
    for num, _ in degs.values():
        nmax = np.maximum(nmax, num)
    npts = int(np.prod(nmax + 1))
    if npts > max_points:
        return False, f"degree bound needs {npts} exact evaluations (> {max_points})"
    axes = []
    for j in range(d):
        lo = Fraction(box.lo[j]).limit_denominator(10**6)
        hi = Fraction(box.hi[j]).limit_denominator(10**6)
        if hi == lo:
            hi = lo + 1
        k = int(nmax[j]) + 1
        # interior points (avoids poles at box ends such as a zero mass)
        axes.append([lo + (hi - lo) * Fraction(i + 1, k + 1) for i in range(k)])
    for point in itertools.product(*axes):
        try:
            vals = _frac_eval(fun, point)
        except ZeroDivisionError:
            return False, f"division by zero at the exact grid point {[float(x) for x in point]}"
        bad = [i for i, v in enumerate(vals) if v != 0]
        if bad:
            return False, f"entry {bad[0]} is {float(vals[bad[0]]):.3g} at {[float(x) for x in point]}"
    return True, (
        f"rational identity proven exactly: numerator degrees {nmax.tolist()} per parameter, "
        f"{npts} exact evaluations on a product grid"
    )


# ----------------------------------------------------------------------------- plant derivative data


def plant_derivative_function(plant, Ts: float, box: Box) -> ca.Function:
    """SX function θ_box -> [vec X, vec X_j (j=1..d), vec X_jj (j=1..d), vec C, vec C_jj (j=1..d)].

    ``X(θ) = Ts [[A_c, B_c], [0, 0]]`` (column-major vec); only the box parameters are symbols, the fixed
    ones are substituted. Used for the interval enclosures of the remainder bound.
    """
    th = ca.SX.sym("theta", box.d)
    full = []
    for name in plant.param_names:
        if name in box.names:
            full.append(th[box.names.index(name)])
        elif name in box.fixed:
            full.append(ca.SX(box.fixed[name]))
        else:
            raise ProblemError(f"parameter {name!r} is neither in the box nor fixed; give it a value")
    theta = ca.vertcat(*full)
    A = plant.A_fun(theta)
    B = plant.B_fun(theta)
    C = plant.C_fun(theta)
    n, m = A.shape[0], B.shape[1]
    X = ca.vertcat(ca.horzcat(A, B), ca.SX.zeros(m, n + m)) * float(Ts)
    vX = ca.vec(X)
    vC = ca.vec(C)
    JX = ca.jacobian(vX, th)
    JC = ca.jacobian(vC, th)
    parts = [vX]
    parts += [JX[:, j] for j in range(box.d)]
    parts += [ca.jacobian(JX[:, j], th)[:, j] for j in range(box.d)]
    parts += [vC]
    parts += [ca.jacobian(JC[:, j], th)[:, j] for j in range(box.d)]
    out = ca.densify(ca.vertcat(*parts))
    return ca.Function("zoh_derivatives", [th], [out], ["theta"], ["d"])


def cell_enclosures(fun: ca.Function, box: Box, n: int, m: int, p: int, cell_lo, cell_hi) -> dict:
    """Interval enclosures per cell of X, X_j, X_jj, C, C_jj (see :func:`plant_derivative_function`).

    Returns a dict of ``lo``/``hi`` arrays: ``X`` (K, q, q), ``Xj``/``Xjj`` (K, d, q, q), ``C`` (K, p, n),
    ``Cjj`` (K, d, p, n) with ``q = n + m`` (row-major NumPy layout).
    """
    lo, hi = interval_eval(fun, cell_lo, cell_hi)
    K, d, q = lo.shape[0], box.d, n + m
    sizes = [q * q] * (1 + 2 * d) + [p * n] * (1 + d)
    offs = np.cumsum([0] + sizes)

    def take(arr, i, shape):
        block = arr[:, offs[i] : offs[i + 1]]
        r, c = shape
        return block.reshape(K, c, r).transpose(0, 2, 1)  # column-major vec -> matrix

    out = {}
    for tag, a in (("lo", lo), ("hi", hi)):
        out["X_" + tag] = take(a, 0, (q, q))
        out["Xj_" + tag] = np.stack([take(a, 1 + j, (q, q)) for j in range(d)], axis=1)
        out["Xjj_" + tag] = np.stack([take(a, 1 + d + j, (q, q)) for j in range(d)], axis=1)
        out["C_" + tag] = take(a, 1 + 2 * d, (p, n))
        out["Cjj_" + tag] = np.stack([take(a, 2 + 2 * d + j, (p, n)) for j in range(d)], axis=1)
    return out


def _absmax(lo, hi):
    return np.maximum(np.abs(lo), np.abs(hi))


def _norm2(M):
    """Spectral norms of a stack of matrices (last two axes), rounded up by a relative 1e-12."""
    return np.linalg.norm(M, 2, axis=(-2, -1)) * (1 + 1e-12) if M.size else np.zeros(M.shape[:-2])


# ------------------------------------------------------------------------------ closed-loop structure


def loop_structure_residual(Acl, A, B, C, Ak, Bk, Ck, Dk) -> float:
    """``‖Acl - [[A + B Dk C, B Ck], [Bk C, Ak]]‖ / max(1, ‖Acl‖)`` (state order [plant; controller])."""
    n = A.shape[0]
    nc = Ak.shape[0]
    ref = np.zeros((n + nc, n + nc))
    ref[:n, :n] = A + B @ Dk @ C
    ref[:n, n:] = B @ Ck
    ref[n:, :n] = Bk @ C
    ref[n:, n:] = Ak
    return float(np.linalg.norm(Acl - ref) / max(1.0, np.linalg.norm(Acl)))


def _controller_mats(controller):
    mats = []
    for nm in ("Ak", "Bk", "Ck", "Dk"):
        M = np.asarray(getattr(controller, nm), dtype=float)
        mats.append(M)
    Ak, Bk, Ck, Dk = mats
    nc = Ak.shape[0] if Ak.size else 0
    m, p = Dk.shape
    return (
        Ak.reshape(nc, nc),
        Bk.reshape(nc, p),
        Ck.reshape(m, nc),
        Dk,
    )


@dataclass(frozen=True)
class Cover:
    """The sound cover of the closed loop over a box (module docstring).

    Attributes
    ----------
    box : Box
    counts : tuple of int
        Grid nodes per parameter.
    nodes : (N, d) array
    cells : tuple of tuples of node indices
    delta : (n_cells,) array
        Remainder radius per cell, in certificate coordinates.
    matrices : (N, nr, nr) array
        Closed-loop node matrices in certificate coordinates (scaled and, if deflated, compressed).
    full_matrices : (N, ncl, ncl) array
        Closed-loop node matrices as returned by ``closed_loop_matrix`` (original coordinates).
    scaling : (ncl,) array
        Diagonal similarity ``T = diag(scaling)`` of the closed-loop state (plant, then controller).
    input_scaling : (m,) array
    output_scaling : (p,) array
        Scalings used in the bound (they do not change the certificate matrices).
    basis : (ncl, nr) array
        ``V⊥``: certificate matrix ``= V⊥ᵀ T A_cl T⁻¹ V⊥`` (identity if not deflated).
    deflated : (ncl, k) array
        Orthonormal basis (scaled coordinates) of the invariant unit-circle subspace removed (k may be 0).
    deflation_proof : str
    structure_residual : float
        Max over nodes of :func:`loop_structure_residual`.
    components : dict
        Per-cell bound components (for reports).
    argument : str
    """

    box: Box
    counts: tuple
    nodes: np.ndarray
    cells: tuple
    delta: np.ndarray
    matrices: np.ndarray
    full_matrices: np.ndarray
    scaling: np.ndarray
    input_scaling: np.ndarray
    output_scaling: np.ndarray
    basis: np.ndarray
    deflated: np.ndarray
    deflation_proof: str
    structure_residual: float
    components: dict
    argument: str = ARGUMENT

    def matrix_set(self):
        from .analysis import MatrixSet  # local: keeps this module importable without cvxpy

        return MatrixSet(self.matrices, self.cells, self.delta, description=f"grid {list(self.counts)}")


def _diameter_f(stack: np.ndarray) -> float:
    """``max_{i<k} ‖M_i - M_k‖_F`` over a stack of matrices (an upper bound of the 2-norm diameter)."""
    i, k = np.triu_indices(stack.shape[0], 1)
    if i.size == 0:
        return 0.0
    return float(np.sqrt(((stack[i] - stack[k]) ** 2).sum(axis=(-2, -1))).max()) * (1 + 1e-12)


_DU_GRID = 10.0 ** np.arange(-6.0, 6.5, 1.0)


def _e_remainder(parts: dict, Dx, du) -> np.ndarray:
    """E-remainder bound per cell for each input scaling of ``du * _DU_GRID`` (step 2), shape (G, Kc).

    ``b = Σ_j h_j²/8 · e^{μ̄}(‖Y_jj‖ + ‖Y_j‖²)`` with ``Y = D X D⁻¹``, ``D = diag(Dx, u)``.
    """
    n = Dx.size
    G = _DU_GRID.size
    D = np.empty((G, n + du.size))
    D[:, :n] = Dx[None]
    D[:, n:] = du[None] * _DU_GRID[:, None]
    Sq = D[:, :, None] / D[:, None, :]  # (G, q, q)
    Xlo = parts["X_lo"][None] * Sq[:, None]
    Xhi = parts["X_hi"][None] * Sq[:, None]
    mid = 0.5 * (Xlo + Xhi)
    rad = 0.5 * (Xhi - Xlo)
    smid = 0.5 * (mid + np.swapaxes(mid, -1, -2))
    srad = 0.5 * (rad + np.swapaxes(rad, -1, -2))
    mu = np.linalg.eigvalsh(smid)[..., -1] + _norm2(srad)  # (G, Kc)
    nXj = _norm2(parts["Xj_abs"][None] * Sq[:, None, None])  # (G, Kc, d)
    nXjj = _norm2(parts["Xjj_abs"][None] * Sq[:, None, None])
    h2 = parts["h"][None] ** 2 / 8.0
    with np.errstate(over="ignore"):
        growth = np.exp(np.minimum(mu, 700.0))
    return (h2 * growth[..., None] * (nXjj + nXj**2)).sum(axis=-1) * (1 + 1e-12)


def _delta_from_parts(parts: dict, Dx, du, Dc, Sy, K: dict) -> np.ndarray:
    """Remainder radius per cell for given diagonal scalings (module docstring, step 3).

    Scalings: plant states ``Dx``, input ``du``, controller states ``Dc``, outputs ``Sy`` (the loop
    only contains the products ``Dk C``, ``Bk C``, so output scaling is free). In these coordinates,
    with ``R_E = [R_A, R_B]``::

        top    <= ρ_A + ρ_B (‖Dk‖ (max‖C_i‖ + ρ_C) + ‖Ck‖) + max‖B_i Dk‖ ρ_C + diam(B_i Dk) diam(C_i)
        bottom <= ‖Bk‖ ρ_C

    ``ρ_A = min_u b(u)`` and ``ρ_B = min_u (u/du) b(u)`` where ``b(u)`` is the E-remainder bound with
    input scaling u (the A block does not depend on it; the B block scales with 1/u).
    """
    if "Xj_abs" not in parts:
        parts["Xj_abs"] = _absmax(parts["Xj_lo"], parts["Xj_hi"])
        parts["Xjj_abs"] = _absmax(parts["Xjj_lo"], parts["Xjj_hi"])
        parts["Cjj_abs"] = _absmax(parts["Cjj_lo"], parts["Cjj_hi"])
    n = Dx.size
    bs = _e_remainder(parts, Dx, du)  # (G, Kc)
    rho_A = bs.min(axis=0)
    rho_B = (bs * _DU_GRID[:, None]).min(axis=0)
    Sc = Sy[:, None] / Dx[None, :]
    nCjj = _norm2(parts["Cjj_abs"] * Sc)
    rho_C = ((parts["h"] ** 2 / 8.0) * nCjj).sum(axis=1) * (1 + 1e-12)
    Dk = du[:, None] * K["Dk"] / Sy[None, :]
    Ck = du[:, None] * K["Ck"] / Dc[None, :] if Dc.size else K["Ck"]
    Bk = Dc[:, None] * K["Bk"] / Sy[None, :] if Dc.size else K["Bk"]
    nDk, nCk, nBk = (float(np.linalg.norm(M, 2)) * (1 + 1e-12) if M.size else 0.0 for M in (Dk, Ck, Bk))
    Bn = parts["Etop"][:, :, n:] * (Dx[:, None] / du[None, :])  # (N, n, m) scaled B_i
    BD = Bn @ Dk  # (N, n, p)
    Cn = parts["Cnode"] * Sc
    nBD = _norm2(BD)
    nC = _norm2(Cn)
    top, bot = [], []
    for c, cell in enumerate(parts["cells"]):
        idx = np.array(cell)
        Cb = nC[idx].max()
        t = (
            rho_A[c]
            + rho_B[c] * (nDk * (Cb + rho_C[c]) + nCk)
            + nBD[idx].max() * rho_C[c]
            + _diameter_f(BD[idx]) * _diameter_f(Cn[idx])
        )
        top.append(t)
        bot.append(nBk * rho_C[c])
    top, bot = np.array(top), np.array(bot)
    delta = np.sqrt(top**2 + bot**2) * (1 + 1e-12)
    parts["_last"] = {"rho_A": rho_A, "rho_B": rho_B, "rho_C": rho_C, "top": top, "bottom": bot}
    return delta


def _auto_scaling(parts, n, m, nc, p, K, iters: int = 400):
    """Diagonal scalings (states, input, controller states, outputs) minimising the largest cell radius."""
    import scipy.optimize as so

    def unpack(z):
        z = np.clip(z, -30, 30)
        Dx = np.exp(np.concatenate([[0.0], z[: n - 1]]))
        du = np.exp(z[n - 1 : n - 1 + m])
        Dc = np.exp(z[n - 1 + m : n - 1 + m + nc])
        Sy = np.exp(z[n - 1 + m + nc :])
        return Dx, du, Dc, Sy

    def f(z):
        return float(np.log(_delta_from_parts(parts, *unpack(z), K).max() + 1e-300))

    z0 = np.zeros(n - 1 + m + nc + p)
    best = so.minimize(f, z0, method="Powell", options={"maxiter": iters, "xtol": 1e-2, "ftol": 1e-3})
    z = best.x if best.fun < f(z0) else z0
    return unpack(z)


def _box_corner_nodes(box: Box, nodes: np.ndarray) -> list:
    """Indices of the grid nodes at the corners of the box."""
    out = []
    for corner in itertools.product(*[(lo, hi) if hi > lo else (lo,) for lo, hi in zip(box.lo, box.hi)]):
        dist = np.abs(nodes - np.array(corner)[None]).max(axis=1)
        out.append(int(np.argmin(dist)))
    return out


def _unit_circle_subspace(mats: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal basis of the common eigenvectors of all ``mats`` for the eigenvalue 1."""
    ncl = mats.shape[1]
    stacked = (mats - np.eye(ncl)[None]).reshape(-1, ncl)
    _, s, Vt = np.linalg.svd(stacked)
    scale = max(1.0, float(np.abs(mats).max()))
    k = int(np.sum(s < tol * scale * math.sqrt(mats.shape[0])))
    return Vt[ncl - k :].T if k else np.zeros((ncl, 0))


def _nice(v: np.ndarray) -> list:
    """Rationalise a direction: scale so the largest entry is 1, snap entries to small fractions."""
    v = v / v[np.argmax(np.abs(v))]
    out = []
    for x in v:
        f = Fraction(float(x)).limit_denominator(1000)
        out.append(f if abs(float(f) - x) < 1e-9 else None)
    return out


def _prove_invariance(plant, box, V0_full, n, Ck, Dk, Cnode) -> tuple[bool, str]:
    """Exact argument that span(V0) is invariant for every θ of the box (module docstring, step 4)."""
    if V0_full.shape[1] != 1:
        return False, f"{V0_full.shape[1]} common unit-circle directions; the exact argument covers one"
    v = V0_full[:, 0]
    x0, xc0 = v[:n], v[n:]
    if np.linalg.norm(x0) < 1e-9 * np.linalg.norm(v):
        return False, "the unit-circle direction has no plant part"
    u0 = Ck @ xc0 + Dk @ (Cnode[0] @ x0)
    w = np.concatenate([x0, u0])
    nice = _nice(w)
    if any(f is None for f in nice):
        return False, f"plant direction [x0; u0] = {w.tolist()} is not a small rational vector"
    th = ca.SX.sym("theta", box.d)
    full = []
    for name in plant.param_names:
        full.append(th[box.names.index(name)] if name in box.names else ca.SX(box.fixed[name]))
    theta = ca.vertcat(*full)
    A, B, C = plant.A_fun(theta), plant.B_fun(theta), plant.C_fun(theta)
    wx = ca.DM([float(f) for f in nice[:n]])
    wu = ca.DM([float(f) for f in nice[n:]])
    expr = ca.vertcat(ca.mtimes(A, wx) + ca.mtimes(B, wu), ca.mtimes(C, wx))
    fun = ca.Function("zero_direction", [th], [ca.densify(expr)])
    ok, detail = rational_identity(fun, box)
    txt = "[" + ", ".join(str(f) for f in nice) + "]"
    if ok:
        return True, (
            f"A_c(θ) x0 + B_c(θ) u0 = 0 and C(θ) x0 = 0 for every θ with [x0; u0] = {txt} ({detail}); "
            f"hence e^(X(θ)) [x0; u0] = [x0; u0]: an invariant zero at z = 1 for the whole box, met by a "
            f"controller steady state that holds u0 with zero error"
        )
    return False, f"could not prove A_c(θ) x0 + B_c(θ) u0 = 0, C(θ) x0 = 0 for [x0; u0] = {txt}: {detail}"


def cover_box(
    plant,
    Ts: float,
    box: Box,
    controller,
    *,
    closed_loop: Callable,
    counts: Sequence[int],
    scaling=None,
    deflate: bool = True,
    node_cache: dict | None = None,
) -> Cover:
    """Build the sound cover of the closed loop over ``box`` (module docstring).

    Parameters
    ----------
    plant : studio.plant.SymbolicPlant
    Ts : float
    box : Box
    controller : object with ``Ak, Bk, Ck, Dk`` (e_y -> u_fb, discrete)
    closed_loop : callable ``(A, B, C, controller) -> A_cl``
        ``studio.loop.closed_loop_matrix`` (the function the simulator uses).
    counts : grid nodes per parameter (>= 2 for a parameter of non-zero width).
    scaling : None (automatic), or a tuple ``(Dx, du, Dc, Sy)`` of positive vectors.
    deflate : bool
        Remove a common unit-circle mode if one is proven invariant (step 4).

    Raises
    ------
    IntervalUnsupported
        If the plant expressions cannot be bounded by interval arithmetic.
    StudioError
        If ``closed_loop`` does not have the structure ``[[A + B Dk C, B Ck], [Bk C, Ak]]``.
    """
    from ..discretize import zoh

    Ak, Bk, Ck, Dk = _controller_mats(controller)
    nodes, cells, clo, chi = grid_cells(box, counts)
    N = nodes.shape[0]
    fulls, Etops, Cs, resid = [], [], [], 0.0
    n = m = p = None
    for th in nodes:
        key = tuple(np.round(th, 12))
        if node_cache is not None and key in node_cache:
            Ad, Bd, C = node_cache[key]
        else:
            Ac, Bc, C = plant.matrices(box.params(th))
            Ad, Bd = zoh(Ac, Bc, Ts)
            if node_cache is not None:
                node_cache[key] = (Ad, Bd, C)
        n, m, p = Ad.shape[0], Bd.shape[1], C.shape[0]
        Acl = np.asarray(closed_loop(Ad, Bd, C, controller), dtype=float)
        resid = max(resid, loop_structure_residual(Acl, Ad, Bd, C, Ak, Bk, Ck, Dk))
        fulls.append(Acl)
        Etops.append(np.hstack([Ad, Bd]))
        Cs.append(C)
    if resid > 1e-10:
        raise StudioError(
            f"closed_loop_matrix differs from [[A + B Dk C, B Ck], [Bk C, Ak]] by {resid:.2e} (relative); "
            f"the cover needs the state order [plant; controller] with u = u_ff + Ck xc + Dk e_y"
        )
    fulls = np.array(fulls)
    nc = Ak.shape[0]
    fun = plant_derivative_function(plant, Ts, box)
    parts = cell_enclosures(fun, box, n, m, p, clo, chi)
    parts.update(h=chi - clo, cells=cells, Etop=np.array(Etops), Cnode=np.array(Cs))
    K = {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk}
    if scaling is None:
        # tune on one cell (the whole box, its corners are grid nodes): cheap and representative
        corners = _box_corner_nodes(box, nodes)
        whole = cell_enclosures(fun, box, n, m, p, box.lo[None], box.hi[None])
        whole.update(
            h=box.widths[None],
            cells=[tuple(range(len(corners)))],
            Etop=np.array(Etops)[corners],
            Cnode=np.array(Cs)[corners],
        )
        Dx, du, Dc, Sy = _auto_scaling(whole, n, m, nc, p, K)
    else:
        Dx, du, Dc, Sy = (np.asarray(s, dtype=float).reshape(-1) for s in scaling)
    delta = _delta_from_parts(parts, Dx, du, Dc, Sy, K)
    comps = {k: v.tolist() for k, v in parts["_last"].items()}
    T = np.concatenate([Dx, Dc])
    scaled = T[None, :, None] * fulls / T[None, None, :]
    ncl = n + nc
    basis = np.eye(ncl)
    V0 = np.zeros((ncl, 0))
    proof = "no common unit-circle mode: nothing deflated"
    if deflate:
        V0 = _unit_circle_subspace(scaled, 1e-9)
        if V0.shape[1]:
            V0_full = V0 / T[:, None]  # back to original coordinates
            ok, proof = _prove_invariance(plant, box, V0_full, n, Ck, Dk, np.array(Cs))
            if ok:
                Q, _ = np.linalg.qr(np.hstack([V0, np.eye(ncl)]))
                basis = Q[:, V0.shape[1] :ncl]
                res = max(float(np.linalg.norm(M @ V0 - V0)) for M in scaled)
                proof += f"; floating-point residual max ‖A_cl v - v‖ over the nodes = {res:.1e}"
            else:
                V0 = np.zeros((ncl, 0))
    mats = np.einsum("ji,njk,kl->nil", basis, scaled, basis)
    return Cover(
        box=box,
        counts=tuple(int(k) for k in counts),
        nodes=_ro(nodes),
        cells=tuple(cells),
        delta=_ro(delta),
        matrices=_ro(mats),
        full_matrices=_ro(fulls),
        scaling=_ro(T),
        input_scaling=_ro(du),
        output_scaling=_ro(Sy),
        basis=_ro(basis),
        deflated=_ro(V0),
        deflation_proof=proof,
        structure_residual=resid,
        components=comps,
    )
