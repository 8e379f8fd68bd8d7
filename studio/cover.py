"""A sound polytopic cover of the sampled closed loop over a whole parameter box (docs/methods.md §2.8).

No cvxpy here (NumPy, SciPy and CasADi only), so :mod:`studio.certificate` can re-run it. The box and
its grid are :mod:`studio.box`; the interval, exact-rational and degree evaluations of CasADi graphs are
:mod:`studio.symbolic`; this module owns the argument built from them: the lift, the cells' remainder
bounds, the deflation and the certificate coordinates.

Problem: ``A_d(θ) = e^{A_c(θ) Ts}`` is not affine in masses and stiffnesses, so stability at the box
vertices proves nothing in between. The argument used (stated in every certificate):

1. **Exact affine lift.** The entries of ``[A_c, B_c; C](θ)`` are written exactly as affine functions
   of a few of them, ``φ = (φ_1..φ_r)`` (e.g. ``c_c/m_c``, ``c_c/m_w``, ...): :func:`affine_lift` finds
   the relations and proves them in exact rational arithmetic (:func:`rational_identity`). The physical
   box maps into the φ-box, the outward-rounded interval hull of φ over the box
   (:func:`studio.symbolic.interval_eval`); certifying the φ-box (a superset) certifies the physical box.
   Where the fit of the entries on each other needs many ratios (decimals such as ``a_f = 1.1`` are no short
   binary fractions, so every entry becomes a ratio of its own), the lift is taken on the *monomials* of the
   entries (:func:`_monomial_lift`: an exact expansion of the expression graph into sums of constant multiples
   of ``Π θ_j^{e_j}``, the graph's own doubles as coefficients). **Multi-affine lift:** where every parameter
   enters those monomials with exponents of one sign and modulus 1 (masses as ``1/m``, springs and dampers as
   ``c``, ``d``), the cover's coordinates are ``ψ_j = θ_j`` or ``1/θ_j`` and each term is a product of distinct
   ψ_j (``Lift.monomials``): the ψ-box is the exact image of the physical box (every node a physical plant),
   and it has one coordinate per uncertain parameter, not one per ratio (a half car with body mass, pitch
   inertia, a wheel mass, a spring and a damper: 5 coordinates and 32 corners instead of 9 ratios and 512).
   X(ψ) is then affine in each ψ_j separately, ``∂_jj X = 0``, and the remainder bound of step 3 holds with
   the slopes ``X_j(ψ)`` taken at their sups over the cell plus the mixed terms ``X_jk``
   (:func:`_multi_affine_data`).
2. **Grid and cells.** The φ-box is cut into cells by ``k_j`` nodes per φ_j (per-parameter counts,
   refined where the remainder matters, :func:`studio.lmi.certify.refine_counts`). In a cell with widths ``h_j`` the
   multilinear interpolant ``I f(φ) = Σ_i α_i(φ) f(φ_i)`` over its ``2^r`` corners has weights
   ``α_i >= 0`` summing to one, and for every scalar entry ``|f - I f| <= Σ_j h_j²/8 · sup_cell
   |∂²f/∂φ_j²|`` (tensor product of 1-D linear interpolation, each a convex combination with error
   ``h²/8 sup|f''|``).
3. **Entrywise curvature of the sampled loop.** With ``X(φ) = Ts [[A_c, B_c], [0, 0]]`` affine,
   ``E = e^X`` (``E[:n] = [A_d, B_d]``) and C affine, the loop of ``studio.loop.closed_loop_matrix``
   (checked at every node) is ``[[[I 0] E W(C)], [Bk C, Ak]]`` with ``W(C) = [[I, 0], [Dk C, Ck]]``.
   The controller rows ``[Bk C, Ak]`` are affine in φ, so interpolation is exact there; the plant rows
   have ``∂_jj = [I 0](E_jj W + 2 E_j W_j)``. Its value at the cell centre is computed exactly
   (block-triangular exponential, Van Loan); its variation over the cell is bounded entry by entry
   through ``∂_k∂_jj = [I 0](E_jjk W + E_jj W_k + 2 E_jk W_j)`` and the Dyson-series form of the
   derivatives of the exponential, ``|e^{sX}| <= Ē := e^{M⁺}`` for ``s ∈ [0, 1]`` (M⁺ the
   non-negative part of the Metzler majorant of X over the cell), so that e.g.
   ``|E_jjk| <= (Ē|X_j|Ē|X_j|Ē|X_k|Ē + Ē|X_j|Ē|X_k|Ē|X_j|Ē + Ē|X_k|Ē|X_j|Ē|X_j|Ē)/3``. The result is an
   entrywise bound ``|Δ_ab| <= D_ab`` on the remainder ``Δ = A_cl(φ) - I A_cl(φ)`` (plant rows only).
   Entrywise majorants are invariant under diagonal scaling, so no scaling has to be chosen.
4. **Unit-circle modes** (optional deflation). If all node matrices share k >= 1 independent eigenvectors
   for the eigenvalue 1 (e.g. the invariant zero z = 1 of velocity/acceleration outputs meeting an
   integrator of the controller: once per drive on a multi-post rig, a constant offset of each post), a
   basis of small rational vectors of their plant parts ``[x₀; u₀]`` is taken (the reduced row echelon
   form, pivots in the inputs first: one direction per drive), and each basis vector is proven to satisfy
   ``A_c x₀ + B_c u₀ = 0``, ``C x₀ = 0`` exactly: term by term of the exact lift (then for every φ of the
   φ-box), else, when the lift cannot show it (its ratios vary independently, e.g. ``c_w/m_w`` and
   ``(c_c + c_w)/m_w``, so some φ-box points are no physical plant; or the problem's decimals such as
   ``a_f = 1.1`` are folded into the lift as doubles), on the common eigenspace at points of the physical
   box, as a rational identity in θ (:func:`rational_identity`) of the plant with the fixed parameters at
   their decimal values. Then ``e^{X} [x₀; u₀] = [x₀; u₀]``, the span V0 of the k directions is invariant
   (on the φ-box, or at every physical point), and the dynamics on the quotient are
   ``Ã = V⊥ᵀ A_cl V⊥`` (V⊥ an orthonormal basis of V0⊥), certified on the whole φ-box: where V0 is
   invariant the spectrum is ``{1 (k times, semisimple: k independent eigenvectors)} ∪ λ(Ã)``. The
   controller part (``Ak xc₀ = xc₀`` with ``Ck xc₀ = u₀``) and the double-precision rounding of the
   decimals are checked in floating point (residuals stated in the proof).
5. **Certificate coordinates.** The matrices handed to the LMIs are ``R V⊥ᵀ T A_cl T⁻¹ V⊥ R⁻¹`` (T a
   power-of-two balancing of the mean node matrix, R the Cholesky factor of its Lyapunov matrix; both
   only improve the numerics). The remainder keeps its structure exactly:
   ``R V⊥ᵀ T Δ T⁻¹ V⊥ R⁻¹ = U Θ Vr`` with ``U = R V⊥ᵀ [I; 0] T_x``, ``Vr = T⁻¹ V⊥ R⁻¹`` and
   ``|Θ_ab| <= D_ab``; :mod:`studio.lmi.analysis` certifies it with row and column multipliers
   (an S-procedure), no norm bound of Δ is used.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from .box import Box, grid_bytes, grid_cells, grid_shape, memory_budget
from .discretize import readonly, zoh
from .errors import DesignError, DimensionError, ProblemError, StudioError
from .invariance import (
    controller_residual,
    directions,
    exact_grid,
    offsets_text,
    physical_points,
    plant_parts,
    prove_invariance,
    prove_invariance_on_box,
    rational_identity,
    relative_scope,
    unit_circle_subspace,
    vector_text,
)
from .symbolic import IntervalUnsupported, Semantics, degree_bounds, interval_eval, program, rational_eval, walk

if TYPE_CHECKING:
    from .plant import SymbolicPlant
    from .smc import Controller

__all__ = [
    "Cover",
    "rational_identity",
    "Lift",
    "affine_lift",
    "loop_structure_residual",
    "cover_box",
    "cover_bytes",
    "check_cover_size",
    "ratio_parameters",
    "remainder_maps",
    "balancing",
    "lyapunov_coordinates",
    "entry_bounds",
    "ARGUMENT",
    "relative_scope",
]

ARGUMENT = (
    "grid-interpolation cover of the continuum: the plant matrices are proven (exact rational arithmetic) to be "
    "affine in a few ratios phi (e.g. c_c/m_c); the physical box lies in the interval hull of phi (the phi-box); "
    "the phi-box is cut into grid cells (per-parameter node counts), and in each cell every sampled closed-loop "
    "matrix equals a convex combination of the cell's corner matrices plus a remainder whose entries are bounded "
    "by |Delta_ab| <= sum_j h_j^2/8 sup |d2 A_cl,ab/dphi_j^2| (exact at the cell centre via a block-triangular "
    "matrix exponential, plus an entrywise Dyson-series majorant of the third derivatives over the cell; the "
    "controller rows are affine, hence exact); the LMIs with row/column multipliers (S-procedure) hold at every "
    "node for every remainder with these entry bounds, which proves every matrix of the box"
)


# ------------------------------------------------------------- exact identity with fractional coefficients


def _rows_identity(resid: ca.Function, fv: ca.Function, fterms: ca.Function, rows: list, box: Box, *,
                   max_points: int = 20000) -> tuple[bool, str]:
    """Prove ``v(θ) ≡ rows @ [1; t(θ)]`` with exact fractions ``rows`` that are no doubles (so no SX graph holds
    them): as :func:`rational_identity`, on a product grid of ``deg_j + 1`` interior points per parameter, the
    degrees bounded on ``resid`` (the same expression with the rounded coefficients: the degree count is
    structural), ``v`` and ``t`` evaluated exactly (:func:`studio.symbolic.rational_eval`) and the right-hand
    side summed in fractions."""
    try:
        degs = degree_bounds(program(resid))
        pv, pt = program(fv), program(fterms)
    except IntervalUnsupported as exc:
        return False, f"not a rational expression ({exc})"
    nmax, axes, why = exact_grid(degs, box, max_points=max_points)
    if axes is None:
        return False, why
    for point in itertools.product(*axes):
        try:
            vals = rational_eval(pv, list(point))
            t = [Fraction(1)] + rational_eval(pt, list(point))
        except ZeroDivisionError:
            return False, f"division by zero at the exact grid point {[float(x) for x in point]}"
        for e, (val, row) in enumerate(zip(vals, rows)):
            if sum(c * x for c, x in zip(row, t)) != val:
                return False, f"entry {e} differs at {[float(x) for x in point]}"
    return True, (
        f"rational identity proven exactly (exact fractional coefficients): numerator degrees {nmax.tolist()} per "
        f"parameter, {int(np.prod(nmax + 1))} exact evaluations on a product grid"
    )


# ---------------------------------------------------------------------------------------- affine lift


@dataclass(frozen=True)
class Lift:
    """Exact affine lift of the plant: ``[A_c, B_c; C](θ) = K_0 + Σ_k φ_k(θ) K_k`` (step 1).

    ``φ_k`` are a few entries of the plant matrices (basis functions, e.g. ``c_c/m_c``); every other entry
    is an exact rational combination of them (proven by :func:`rational_identity`). The physical box
    maps into the box :attr:`box` of φ (interval hull, outward rounded), which the cover then covers.

    Attributes
    ----------
    basis : tuple of str
        The φ_k as expressions of the parameters.
    box : Box
        φ-box (names = basis), nominal = φ(θ_nominal).
    theta_box : Box
        The physical box it was made from.
    X0 : (q, q), Xk : (r, q, q)
        ``X(φ) = Ts [[A_c, B_c], [0, 0]] = X0 + Σ φ_k Xk``, q = n + m.
    C0 : (p, n), Ck : (r, p, n)
    coefficients : list
        Exact coefficients (strings of fractions) of every entry of ``[vec A; vec B; vec C]`` in
        ``[1, φ_1, ..., φ_r]``.
    n, m, p : int; Ts : float
    proof : str
    """

    basis: tuple
    box: Box
    theta_box: Box
    X0: np.ndarray
    Xk: np.ndarray
    C0: np.ndarray
    Ck: np.ndarray
    coefficients: list
    n: int
    m: int
    p: int
    Ts: float
    proof: str
    monomials: np.ndarray | None = None

    def terms(self, point: ArrayLike) -> np.ndarray:
        """The values of the lift's terms at a point of :attr:`box`: the point itself (affine lift), or the products
        ``Π_j ψ_j^{e_kj}`` of the multi-affine lift (``monomials`` = the 0/1 exponents e, one row per term)."""
        point = np.asarray(point, dtype=float)
        if self.monomials is None:
            return point
        return np.prod(np.where(self.monomials > 0, point[None, :], 1.0), axis=1)

    def matrices(self, phi: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A_c, B_c, C)`` at a point φ of the lifted box."""
        phi = self.terms(phi)
        X = self.X0 + np.tensordot(phi, self.Xk, axes=1)
        C = self.C0 + np.tensordot(phi, self.Ck, axes=1)
        n = self.n
        return X[:n, :n] / self.Ts, X[:n, n:] / self.Ts, C

    def phi(self, theta: ArrayLike) -> np.ndarray:
        """φ(θ) for a point of the physical box (numerically)."""
        return np.asarray(self._phi_fun(np.asarray(theta, dtype=float)), dtype=float).reshape(-1)

    @property
    def _phi_fun(self):
        return self.__dict__["_fun"]

    @property
    def multi_affine(self) -> bool:
        return self.monomials is not None

    def scaled(self, gamma: float, plant: SymbolicPlant) -> Lift:
        """The lift of the physical box scaled by γ about its nominal point."""
        return affine_lift(plant, self.theta_box.scaled(gamma), self.Ts)


def _plant_sx(plant, box: Box):
    syms = [ca.SX.sym(name) for name in box.names]
    th = ca.vertcat(*syms) if syms else ca.SX(0, 1)
    full = []
    for name in plant.param_names:
        if name in box.names:
            full.append(syms[box.names.index(name)])
        elif name in box.fixed:
            full.append(ca.SX(box.fixed[name]))
        else:
            raise ProblemError(f"parameter {name!r} is neither in the box nor fixed; give it a value")
    theta = ca.vertcat(*full)
    return th, plant.A_fun(theta), plant.B_fun(theta), plant.C_fun(theta)


def _exact_float(f: Fraction) -> bool:
    return Fraction(float(f)) == f


PHYSICAL_ON_TIES = False
"""Take the multi-affine cover also where it has as many coordinates as the affine lift has ratios (its nodes are
physical plants, the affine lift's hull corners need not be). Off by default for now: on the paper problem it
certifies the estimator law (complement rate <= 0.99396 on 48 nodes, the largest node radius 0.97572 = that of the
physical box), where the affine hull has a non-physical corner of radius 1.41, and the certificates, the notebooks
and the tests that state the old figures are to be updated with it."""
MAX_MONOMIAL_TERMS = 256
"""Largest number of terms an intermediate value of the monomial expansion may have (else no monomial lift)."""


def _lmul(a: dict, b: dict) -> dict:
    out: dict = {}
    for ea, ca_ in a.items():
        for eb, cb in b.items():
            e = tuple(x + y for x, y in zip(ea, eb))
            out[e] = out.get(e, Fraction(0)) + ca_ * cb
    out = {e: c for e, c in out.items() if c != 0}
    if len(out) > MAX_MONOMIAL_TERMS:
        raise IntervalUnsupported(f"the monomial expansion exceeds {MAX_MONOMIAL_TERMS} terms")
    return out


def _ladd(a: dict, b: dict, sign: int = 1) -> dict:
    out = dict(a)
    for e, c in b.items():
        out[e] = out.get(e, Fraction(0)) + sign * c
    out = {e: c for e, c in out.items() if c != 0}
    if len(out) > MAX_MONOMIAL_TERMS:
        raise IntervalUnsupported(f"the monomial expansion exceeds {MAX_MONOMIAL_TERMS} terms")
    return out


def _linv(a: dict) -> dict:
    if len(a) != 1:
        raise IntervalUnsupported("division by a sum: the entry is no sum of monomials")
    (e, c), = a.items()
    return {tuple(-x for x in e): 1 / c}


class _Laurent(Semantics):
    """Exact expansion of a rational SX function into sums ``Σ c · Π θ_j^{e_j}`` (integer exponents, exact
    rational coefficients: the doubles of the graph's constants); a division by a sum is not supported."""

    error = IntervalUnsupported
    supported = "the monomial lift needs + - * and divisions by a monomial"
    rules = {
        "assign": lambda a: a,
        "neg": lambda a: {e: -c for e, c in a.items()},
        "twice": lambda a: {e: 2 * c for e, c in a.items()},
        "add": _ladd,
        "sub": lambda a, b: _ladd(a, b, -1),
        "mul": _lmul,
        "sq": lambda a: _lmul(a, a),
        "inv": _linv,
        "div": lambda a, b: _lmul(a, _linv(b)),
    }

    def __init__(self, prog):
        self.d = prog.n_variables
        self.offsets = [prog.offset(i) for i in range(len(prog.in_sizes))]
        self.zero = (0,) * self.d
        self.out: dict = {}

    def constant(self, value):
        return {self.zero: Fraction(value)} if value != 0 else {}

    def input(self, index, entry):
        e = [0] * self.d
        e[self.offsets[index] + entry] = 1
        return {tuple(e): Fraction(1)}

    def output(self, index, entry, value):
        self.out[entry] = value


def _monomial_name(names, e) -> str:
    num = [nm for nm, k in zip(names, e) for _ in range(max(k, 0))]
    den = [nm for nm, k in zip(names, e) for _ in range(max(-k, 0))]
    top = "*".join(num) if num else "1"
    if not den:
        return top
    return f"{top}/{den[0]}" if len(den) == 1 else f"{top}/({'*'.join(den)})"


def _monomial_sx(syms, e):
    out = ca.SX(1)
    for s, k in zip(syms, e):
        for _ in range(abs(k)):
            out = out * s if k > 0 else out / s
    return out


def _multi_affine_coordinates(monos: list, box: Box):
    """``([(parameter index, sign)], exponent rows)`` when every parameter enters the monomials with exponents of
    one sign and modulus <= 1 (then each monomial is a product of distinct ``ψ_j = θ_j^{sign}``) and the box
    keeps the inverted ones away from 0; else None."""
    E = np.array(monos, dtype=int).reshape(len(monos), box.d)
    if E.size == 0 or np.abs(E).max() > 1:
        return None
    cols = []
    for j in range(box.d):
        sg = set(np.sign(E[:, j]).tolist()) - {0}
        if len(sg) > 1:
            return None
        if not sg:
            continue
        sign = sg.pop()
        if sign < 0 and box.lo[j] <= 0 <= box.hi[j]:
            return None
        cols.append((j, sign))
    exps = [[abs(int(E[k, j])) for j, _ in cols] for k in range(E.shape[0])]
    return cols, exps


def _monomial_lift(fv: ca.Function, syms, names, nonconst: list):
    """The lift on the monomials of the entries (module docstring, step 1): every entry of the plant that is a
    sum of constant multiples of monomials ``Π θ_j^{e_j}`` is affine in the distinct non-constant monomials,
    with exact rational coefficients (products and quotients of the graph's doubles, e.g. ``1.1/80`` where a
    wheel mass is fixed: the floating-point matrices carry them rounded, and :func:`entry_bounds` adds what the
    rounding can move, :func:`_coefficient_rounding`). Returns ``(monomials, coefficient rows)`` or None when an
    entry is no such sum (then the entries are fitted on each other)."""
    try:
        terms = walk(fv, _Laurent(program(fv))).out
    except IntervalUnsupported:
        return None
    zero = (0,) * len(names)
    monos: list = []
    for e in range(fv.numel_out()):
        for ex in terms.get(e, {}):
            if ex != zero and ex not in monos:
                monos.append(ex)
    rows = []
    for e in range(fv.numel_out()):
        t = terms.get(e, {})
        rows.append([t.get(zero, Fraction(0))] + [t.get(ex, Fraction(0)) for ex in monos])
    return monos, rows


def affine_lift(plant: SymbolicPlant, box: Box, Ts: float, *, seed: int = 0, multi_affine: bool = True) -> Lift:
    """Find and prove the affine lift of :class:`Lift` for ``plant`` over ``box``."""
    from .plant import refuse_delay

    refuse_delay(plant, "the box certificate")
    th, A, B, C = _plant_sx(plant, box)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    v = ca.vertcat(ca.vec(ca.densify(A)), ca.vec(ca.densify(B)), ca.vec(ca.densify(C)))
    Lv = v.shape[0]
    fv = ca.Function("entries", [th], [ca.densify(v)])
    rng = np.random.default_rng(seed)
    K = 4 * Lv + 8
    pts = box.lo[None] + rng.random((K, box.d)) * box.widths[None]
    V = np.array(fv.map(K)(pts.T), dtype=float).T  # (K, Lv)
    scale = np.maximum(1.0, np.abs(V).max(axis=0))
    nonconst = [e for e in range(Lv) if np.ptp(V[:, e]) > 1e-12 * scale[e]]
    basis: list[int] = []
    coef: dict[int, list[Fraction]] = {}

    def fit(e):
        Q = np.hstack([np.ones((K, 1)), V[:, basis]])
        c, *_ = np.linalg.lstsq(Q, V[:, e], rcond=None)
        fr = [Fraction(float(x)).limit_denominator(10**4) for x in c]
        fr = [Fraction(0) if abs(float(x)) < 1e-12 else x for x in fr]
        if not all(_exact_float(x) for x in fr):
            return None
        res = Q @ np.array([float(x) for x in fr]) - V[:, e]
        return fr if np.abs(res).max() <= 1e-9 * scale[e] else None

    for e in range(Lv):
        if e not in nonconst:
            c0 = Fraction(float(V[0, e]))
            coef[e] = [c0]
            continue
        fr = fit(e) if basis else None
        if fr is None:
            basis.append(e)
            coef[e] = None  # itself
        else:
            coef[e] = fr
    r = len(basis)
    # coefficient vectors in [1, φ_1..φ_r]
    full = np.zeros((Lv, 1 + r))
    cstr = []
    for e in range(Lv):
        if coef[e] is None:
            row = [Fraction(0)] * (1 + r)
            row[1 + basis.index(e)] = Fraction(1)
        else:
            row = list(coef[e]) + [Fraction(0)] * (1 + r - len(coef[e]))
        full[e] = [float(x) for x in row]
        cstr.append([str(x) for x in row])
    phis = ca.vertcat(*[v[e] for e in basis]) if r else ca.SX(0, 1)
    names = tuple(str(v[e]) for e in basis)
    # the monomials of the entries, where they are fewer than the fitted ratios (the fit needs coefficients
    # that are short binary fractions: decimals such as a_f = 1.1 make every entry a ratio of its own)
    mono = _monomial_lift(fv, [th[j] for j in range(box.d)], box.names, nonconst) if r > 1 else None
    psi = None
    if mono is not None and multi_affine:
        psi = _multi_affine_coordinates(mono[0], box)
    use_psi = psi is not None and (len(psi[0]) < r or (PHYSICAL_ON_TIES and len(psi[0]) == r))
    if mono is not None and (len(mono[0]) < r or use_psi):
        monos, rows = mono
        r = len(monos)
        full = np.array([[float(x) for x in row] for row in rows], dtype=float).reshape(Lv, 1 + r)
        cstr = [[str(x) for x in row] for row in rows]
        phis = ca.vertcat(*[_monomial_sx([th[j] for j in range(box.d)], ex) for ex in monos])
        names = tuple(_monomial_name(box.names, ex) for ex in monos)
        term_names = names
    # exact proof that v(θ) = full @ [1; φ(θ)] for every θ (with the exact fractions where they are no doubles)
    resid = v - ca.mtimes(ca.DM(full), ca.vertcat(ca.SX(1), phis))
    rfun = ca.Function("lift_residual", [th], [ca.densify(resid)])
    exact = [[Fraction(x) for x in row] for row in cstr]
    if all(_exact_float(x) for row in exact for x in row):
        ok, detail = rational_identity(rfun, box)
    else:
        ok, detail = _rows_identity(rfun, fv, ca.Function("terms", [th], [ca.densify(phis)]), exact, box)
    if not ok:
        raise IntervalUnsupported(f"the affine lift of the plant could not be proven exactly: {detail}")
    exps = None
    if use_psi:
        # the cover's coordinates: psi_j = theta_j or 1/theta_j; the terms are products of distinct psi_j
        cols, exps = psi
        syms = [th[j] for j in range(box.d)]
        phis = ca.vertcat(*[syms[j] if sg > 0 else 1 / syms[j] for j, sg in cols])
        names = tuple(box.names[j] if sg > 0 else f"1/{box.names[j]}" for j, sg in cols)
        r = len(cols)
    if r:
        fphi = ca.Function("phi", [th], [ca.densify(phis)])
        lo, hi = interval_eval(fphi, box.lo[None], box.hi[None])
        lo, hi = lo[0], hi[0]
        nom = np.array(fphi(box.nominal), dtype=float).reshape(-1)
        lo, hi = np.minimum(lo, nom), np.maximum(hi, nom)
    else:
        fphi = ca.Function("phi", [th], [ca.SX(0, 1)])
        lo = hi = nom = np.zeros(0)
    pbox = Box(names, lo, hi, nom)
    q = n + m

    def unvec(col):
        a = col[: n * n].reshape(n, n, order="F")
        b = col[n * n : n * n + n * m].reshape(n, m, order="F")
        c = col[n * n + n * m :].reshape(p, n, order="F")
        X = np.zeros((q, q))
        X[:n, :n], X[:n, n:] = a, b
        return X * float(Ts), c

    X0, C0 = unvec(full[:, 0])
    nt = full.shape[1] - 1
    Xk = np.array([unvec(full[:, 1 + k])[0] for k in range(nt)]).reshape(nt, q, q)
    Ck = np.array([unvec(full[:, 1 + k])[1] for k in range(nt)]).reshape(nt, p, n)
    lift = Lift(
        basis=names,
        box=pbox,
        theta_box=box,
        X0=readonly(X0),
        Xk=readonly(Xk),
        C0=readonly(C0),
        Ck=readonly(Ck),
        coefficients=cstr,
        n=n,
        m=m,
        p=p,
        Ts=float(Ts),
        proof=(f"[A_c, B_c, C] affine in phi = {list(names)}; {detail}; phi-box = interval hull of the physical box"
               if exps is None else
               f"[A_c, B_c, C] multi-affine in psi = {list(names)} (affine in the {nt} products "
               f"{term_names}, each of distinct psi_j); {detail}; psi-box = interval "
               f"image of the physical box (psi_j = theta_j or 1/theta_j: every point of the psi-box is a physical "
               f"plant)"),
        monomials=None if exps is None else readonly(np.array(exps, dtype=int).reshape(nt, r)),
    )
    lift.__dict__["_fun"] = fphi
    return lift


# ------------------------------------------------------------------------------------- remainder bound

ROUNDING_FLOOR = 1e-12
"""Added to every plant-row remainder bound: covers the floating-point error of the node matrices (the ZOH
by ``scipy.linalg.expm`` is accurate to ~1e-15 on these O(1) matrices)."""


def _zoh_derivatives(X: np.ndarray, Y: np.ndarray):
    """``(∂e^X[Y], ∂²e^X[Y, Y])`` exactly, from ``expm([[X, Y, 0], [0, X, Y], [0, 0, X]])`` (Van Loan)."""
    q = X.shape[0]
    Z = np.zeros((3 * q, 3 * q))
    for i in range(3):
        Z[i * q : (i + 1) * q, i * q : (i + 1) * q] = X
    Z[:q, q : 2 * q] = Y
    Z[q : 2 * q, 2 * q :] = Y
    F = sla.expm(Z)
    return F[:q, q : 2 * q], 2.0 * F[:q, 2 * q :]


def _W(lift: Lift, C: np.ndarray, K: dict) -> np.ndarray:
    """``W(C) = [[I, 0], [Dk C, Ck]]``: closed-loop state ``[x; xc]`` -> plant input space ``[x; u]``."""
    n, m = lift.n, lift.m
    nc = K["Ck"].shape[1]
    W = np.zeros((n + m, n + nc))
    W[:n, :n] = np.eye(n)
    W[n:, :n] = K["Dk"] @ C
    W[n:, n:] = K["Ck"]
    return W


def _W_slopes(lift: Lift, K: dict) -> np.ndarray:
    """``W_k = ∂W/∂φ_k = [[0, 0], [Dk C_k, 0]]`` (r, n + m, n + nc)."""
    n, m = lift.n, lift.m
    nc = K["Ck"].shape[1]
    r = lift.Xk.shape[0]
    out = np.zeros((r, n + m, n + nc))
    for k in range(r):
        out[k, n:, :n] = K["Dk"] @ lift.Ck[k]
    return out


def _center_data(lift: Lift, mid: np.ndarray, K: dict) -> np.ndarray:
    """Exact ``∂²A_cl/∂φ_j²`` (top block rows; the bottom rows ``Bk C`` are affine) at the cell centres.

    ``∂_jj [I 0] E W(C) = [I 0] (E_jj W + 2 E_j W_j)`` with ``W_j = [[0, 0], [Dk C_j, 0]]`` (C affine).
    Returns (Kc, r, n, n + nc) in original coordinates.
    """
    n = lift.n
    nc = K["Ck"].shape[1]
    r = lift.Xk.shape[0]
    Wk = _W_slopes(lift, K)
    out = np.zeros((mid.shape[0], r, n, n + nc))
    for c, ph in enumerate(mid):
        X = lift.X0 + np.tensordot(ph, lift.Xk, axes=1)
        W = _W(lift, lift.C0 + np.tensordot(ph, lift.Ck, axes=1), K)
        for j in range(r):
            Ej, Ejj = _zoh_derivatives(X, lift.Xk[j])
            out[c, j] = (Ejj @ W + 2.0 * Ej @ Wk[j])[:n]
    return out


def _majorant_variation(lift: Lift, mid: np.ndarray, h: np.ndarray, K: dict) -> np.ndarray:
    """Entrywise bound of ``sup_cell |∂_jj A_cl - ∂_jj A_cl(centre)|`` (module docstring, step 3).

    Mean value theorem along the segment from the centre: ``|∂_jj f(φ) - ∂_jj f(c)| <= Σ_k h_k/2 ·
    sup |∂_k ∂_jj f|`` entrywise, with ``∂_k ∂_jj f = [I 0](E_jjk W + E_jj W_k + 2 E_jk W_j)`` and
    ``|E_jj| <= Ē|X_j|Ē|X_j|Ē``, ``|E_jk| <= (Ē|X_j|Ē|X_k|Ē + Ē|X_k|Ē|X_j|Ē)/2``, ``|E_jjk|`` as in
    the module docstring (each derivative of order q of ``e^X`` is a sum over the q! orderings of
    simplex integrals of volume 1/q!). Returns (Kc, r, n, n + nc).
    """
    n = lift.n
    nc = K["Ck"].shape[1]
    r = lift.Xk.shape[0]
    aXk = np.abs(lift.Xk)
    Wk = _W_slopes(lift, K)
    aWk = np.abs(Wk)
    out = np.zeros((mid.shape[0], r, n, n + nc))
    for c in range(mid.shape[0]):
        hk = h[c] / 2.0
        Xm = lift.X0 + np.tensordot(mid[c], lift.Xk, axes=1)
        Xr = np.tensordot(hk, aXk, axes=1)
        Mj = np.abs(Xm) + Xr  # Metzler majorant of X over the cell ...
        np.fill_diagonal(Mj, np.maximum(np.diag(Xm) + np.diag(Xr), 0.0))  # ... with its diagonal clipped at 0
        Eb = sla.expm(Mj)  # >= |e^{sX}| for all s in [0, 1] and X in the cell
        aW = np.abs(_W(lift, lift.C0 + np.tensordot(mid[c], lift.Ck, axes=1), K)) + np.tensordot(hk, aWk, axes=1)
        EX = np.array([Eb @ aXk[j] for j in range(r)])  # Ē|X_j|
        EXE = EX @ Eb  # Ē|X_j|Ē
        for j in range(r):
            Ejj = EX[j] @ EXE[j]  # Ē|Xj|Ē|Xj|Ē
            tot = np.zeros_like(aW)
            for k in range(r):
                if hk[k] == 0.0:
                    continue
                Ejjk = (EX[j] @ EX[j] @ EXE[k] + EX[j] @ EX[k] @ EXE[j] + EX[k] @ EX[j] @ EXE[j]) / 3.0
                Ejk = 0.5 * (EX[j] @ EXE[k] + EX[k] @ EXE[j])
                tot += hk[k] * (Ejjk @ aW + Ejj @ aWk[k] + 2.0 * Ejk @ aWk[j])
            out[c, j] = tot[:n]
    return out


def _term_slopes(E: np.ndarray, lo: np.ndarray, hi: np.ndarray, mid: np.ndarray):
    """Of the products ``t_k(ψ) = Π_j ψ_j^{E_kj}`` (E 0/1) over the cell ``[lo, hi]``: the first partials at the
    centre ``(s, nt)``, entrywise sups of ``|∂_j t_k|`` ``(s, nt)`` and of ``|∂_j ∂_i t_k|`` ``(s, s, nt)`` over the
    cell, and a bound of ``|t_k(ψ) - t_k(mid)|`` ``(nt,)`` over the cell (mean value theorem, ``Σ_j h_j/2 sup|∂_j|``).
    Each ``t_k`` is affine in each ψ_j, so ``∂_jj t_k = 0``."""
    nt, s_ = E.shape
    big = np.maximum(np.abs(lo), np.abs(hi))
    d1c = np.zeros((s_, nt))
    d1 = np.zeros((s_, nt))
    d2 = np.zeros((s_, s_, nt))
    for k in range(nt):
        on = [j for j in range(s_) if E[k, j] > 0]
        for j in on:
            rest = [i for i in on if i != j]
            d1c[j, k] = np.prod(mid[rest]) if rest else 1.0
            d1[j, k] = np.prod(big[rest]) if rest else 1.0
            for i in rest:
                rest2 = [x for x in rest if x != i]
                d2[j, i, k] = np.prod(big[rest2]) if rest2 else 1.0
    dt = ((hi - lo) / 2.0) @ d1
    # outward: the products of floats above are exact to a few ulp; inflate
    return d1c, d1 * (1 + 1e-12), d2 * (1 + 1e-12), dt * (1 + 1e-12)


def _multi_affine_data(lift: Lift, cell_lo: np.ndarray, cell_hi: np.ndarray, K: dict):
    """``(centre values, variation bounds)`` of ``∂_jj A_cl`` per cell for the multi-affine lift, each
    (Kc, s, n, n + nc) (module docstring, step 3, with ``X_j(ψ) = Σ_k ∂_j t_k(ψ) X_k`` depending on the other ψ).

    ``∂_jj [I 0] e^X W = [I 0](D²e^X[X_j, X_j] W + 2 De^X[X_j] W_j)`` (``X_jj = 0``, ``W_jj = 0``), exact at the
    centre (Van Loan); its derivative along ψ_k adds to the affine case the mixed slopes ``X_jk``, ``W_jk``:
    ``∂_k(...) = [I 0]((D³[X_j, X_j, X_k] + 2 D²[X_jk, X_j]) W + D²[X_j, X_j] W_k + 2 (D²[X_j, X_k] + De^X[X_jk]) W_j
    + 2 De^X[X_j] W_jk)``, each bounded by the Dyson majorant ``Ē = e^{M⁺}`` with the slopes at their entrywise sups
    over the cell."""
    n = lift.n
    nc = K["Ck"].shape[1]
    E = np.asarray(lift.monomials) > 0
    s_ = lift.box.d
    Xt, aXt = lift.Xk, np.abs(lift.Xk)
    Wt = _W_slopes(lift, K)  # per term: [[0, 0], [Dk C_k, 0]]
    aWt = np.abs(Wt)
    Kc = cell_lo.shape[0]
    center = np.zeros((Kc, s_, n, n + nc))
    var = np.zeros((Kc, s_, n, n + nc))
    for c in range(Kc):
        lo, hi = cell_lo[c], cell_hi[c]
        mid = 0.5 * (lo + hi)
        hk = (hi - lo) / 2.0
        tm = lift.terms(mid)
        d1c, d1, d2, dt = _term_slopes(E, lo, hi, mid)
        Xm = lift.X0 + np.tensordot(tm, Xt, axes=1)
        Wm = _W(lift, lift.C0 + np.tensordot(tm, lift.Ck, axes=1), K)
        Xj_c = np.tensordot(d1c, Xt, axes=1)  # (s, q, q) at the centre
        Wj_c = np.tensordot(d1c, Wt, axes=1)
        for j in range(s_):
            Ej, Ejj = _zoh_derivatives(Xm, Xj_c[j])
            center[c, j] = (Ejj @ Wm + 2.0 * Ej @ Wj_c[j])[:n]
        aXj = np.tensordot(d1, aXt, axes=1)  # (s, q, q) sup |X_j| over the cell
        aXjk = np.tensordot(d2, aXt, axes=1)  # (s, s, q, q) sup |X_jk|
        aWj = np.tensordot(d1, aWt, axes=1)
        aWjk = np.tensordot(d2, aWt, axes=1)
        Xr = np.tensordot(dt, aXt, axes=1)
        Mj = np.abs(Xm) + Xr
        np.fill_diagonal(Mj, np.maximum(np.diag(Xm) + np.diag(Xr), 0.0))
        Eb = sla.expm(Mj)
        aW = np.abs(Wm) + np.tensordot(dt, aWt, axes=1)
        EX = np.array([Eb @ aXj[j] for j in range(s_)])
        EXE = EX @ Eb
        for j in range(s_):
            Ejj = EX[j] @ EXE[j]
            tot = np.zeros_like(aW)
            for k in range(s_):
                if hk[k] == 0.0:
                    continue
                EXjk = Eb @ aXjk[j, k]
                Ejjk = (EX[j] @ EX[j] @ EXE[k] + EX[j] @ EX[k] @ EXE[j] + EX[k] @ EX[j] @ EXE[j]) / 3.0
                Ejjk = Ejjk + EXjk @ EXE[j] + EX[j] @ EXjk @ Eb
                Ejk = 0.5 * (EX[j] @ EXE[k] + EX[k] @ EXE[j]) + EXjk @ Eb
                tot += hk[k] * (Ejjk @ aW + Ejj @ aWj[k] + 2.0 * Ejk @ aWj[j] + 2.0 * EXE[j] @ aWjk[j, k])
            var[c, j] = tot[:n]
    return center, var


def entry_bounds(lift: Lift, cell_lo: np.ndarray, cell_hi: np.ndarray,
                 controller_mats: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Entrywise remainder bound of the multilinear interpolation of ``A_cl`` over each cell.

    Parameters
    ----------
    lift : Lift
    cell_lo, cell_hi : (Kc, r) arrays, the cells of the φ-grid
    controller_mats : dict with ``Ak, Bk, Ck, Dk``

    Returns
    -------
    bounds : (Kc, n, n + nc) array
        ``|A_cl(φ) - Σ α_i A_cl(φ_i)|_ab <= bounds[c, a, b]`` for every φ of cell c (plant rows a < n;
        the controller rows are exact).
    terms : (Kc, r, n, n + nc) array
        The contribution of each φ_j (``h_j²/8 · sup|∂_jj|``), for refinement.
    """
    mid, h = 0.5 * (cell_lo + cell_hi), cell_hi - cell_lo
    if lift.multi_affine:
        center, var = _multi_affine_data(lift, cell_lo, cell_hi, controller_mats)
    else:
        center = _center_data(lift, mid, controller_mats)
        var = _majorant_variation(lift, mid, h, controller_mats)
    # floating point: the centre values are exact to ~1e-15 relative; inflate generously
    sup = np.abs(center) * (1 + 1e-9) + var * (1 + 1e-9)
    sup = sup + 1e-13 * np.abs(center).max(axis=(2, 3), initial=0.0)[:, :, None, None]
    terms = (h**2 / 8.0)[:, :, None, None] * sup
    # plus an absolute floor for the rounding of the node matrices themselves (ZOH by expm, ~1e-15)
    out = terms.sum(axis=1) * (1 + 1e-12) + ROUNDING_FLOOR
    rnd = _coefficient_rounding(lift, cell_lo, cell_hi, controller_mats)
    return (out if rnd is None else out + rnd), terms


def _coefficient_rounding(lift: Lift, cell_lo: np.ndarray, cell_hi: np.ndarray, K: dict) -> np.ndarray | None:
    """Per cell, an entrywise bound of ``|A_cl(exact coefficients) - A_cl(double coefficients)|`` (plant rows) where
    some exact coefficient of the lift is no double (None if all are): the matrices ``X0, Xk, C0, Ck`` carry them
    rounded, the interpolation is of the rounded plant, and this is what the rounding moves, by the first-order
    Dyson bound ``|e^{X+δ} - e^X| <= Ē |δ| Ē`` (``Ē`` the majorant of the cell with ``|δ|`` added) and
    ``|δW| = [[0, 0], [|Dk| |δC|, 0]]``, times ``1 + 1e-6`` for the higher orders of ``δ ~ 1e-16``."""
    err = np.array([[float(abs(Fraction(float(Fraction(x))) - Fraction(x))) for x in row] for row in lift.coefficients],
                   dtype=float)
    if not err.any():
        return None
    err = err * (1 + 1e-9) + np.where(err > 0, 1e-300, 0.0)
    n, m, p, q = lift.n, lift.m, lift.p, lift.n + lift.m
    nt = err.shape[1] - 1

    def unvec(col):
        X = np.zeros((q, q))
        X[:n, :n] = col[: n * n].reshape(n, n, order="F")
        X[:n, n:] = col[n * n : n * n + n * m].reshape(n, m, order="F")
        return X * float(lift.Ts), col[n * n + n * m :].reshape(p, n, order="F")

    dX0, dC0 = unvec(err[:, 0])
    dX = np.array([unvec(err[:, 1 + k])[0] for k in range(nt)]).reshape(nt, q, q)
    dC = np.array([unvec(err[:, 1 + k])[1] for k in range(nt)]).reshape(nt, p, n)
    aDk = np.abs(K["Dk"])
    nc = K["Ck"].shape[1]
    out = np.zeros((cell_lo.shape[0], n, n + nc))
    for c in range(cell_lo.shape[0]):
        lo, hi = cell_lo[c], cell_hi[c]
        big = np.maximum(np.abs(lo), np.abs(hi))
        tmax = big if lift.monomials is None else np.prod(np.where(np.asarray(lift.monomials) > 0, big[None, :], 1.0),
                                                          axis=1)
        dXc = dX0 + np.tensordot(tmax, dX, axes=1)
        dCc = dC0 + np.tensordot(tmax, dC, axes=1)
        # |X| and |W| over the cell: the corners' terms bound every term of the cell in modulus
        Xa = np.abs(lift.X0) + np.tensordot(tmax, np.abs(lift.Xk), axes=1)
        Ca = np.abs(lift.C0) + np.tensordot(tmax, np.abs(lift.Ck), axes=1)
        Mj = Xa + dXc  # a majorant of X + s δ for s in [0, 1] over the cell (Metzler part clipped below)
        Eb = sla.expm(Mj)
        Wa = np.zeros((q, n + nc))
        Wa[:n, :n] = np.eye(n)
        Wa[n:, :n] = aDk @ Ca
        Wa[n:, n:] = np.abs(K["Ck"])
        dW = np.zeros_like(Wa)
        dW[n:, :n] = aDk @ dCc
        out[c] = ((Eb @ dXc @ Eb @ Wa + Eb @ dW) * (1 + 1e-6))[:n]
    return out


# ---------------------------------------------------------------------------------------------- cover


def loop_structure_residual(Acl: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray, Ak: np.ndarray,
                            Bk: np.ndarray, Ck: np.ndarray, Dk: np.ndarray) -> float:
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
    Ak, Bk, Ck, Dk = (np.asarray(getattr(controller, nm), dtype=float) for nm in ("Ak", "Bk", "Ck", "Dk"))
    m, p = Dk.shape
    nc = Ak.shape[0] if Ak.size else 0
    return Ak.reshape(nc, nc), Bk.reshape(nc, p), Ck.reshape(m, nc), Dk


def remainder_maps(n: int, scaling: ArrayLike, basis: ArrayLike,
                   lyapunov_transform: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``(U, Vr)`` with ``R V⊥ᵀ T Δ T⁻¹ V⊥ R⁻¹ = U Θ Vr`` for a remainder ``Δ = [Θ; 0]`` in plant rows."""
    T = np.asarray(scaling, dtype=float)
    V = np.asarray(basis, dtype=float)
    R = np.asarray(lyapunov_transform, dtype=float)
    ncl = T.size
    top = np.zeros((ncl, n))
    top[:n, :n] = np.diag(T[:n])
    U = R @ V.T @ top
    Vr = (V / T[:, None]) @ np.linalg.inv(R)
    return U, Vr


# ------------------------------------------------------------------------------------------ matrix sets


@dataclass(frozen=True)
class MatrixSet:
    """Matrices ``A_i`` grouped into cells with remainder bounds (module docstring).

    Attributes
    ----------
    matrices : (N, n, n) array
    cells : tuple of tuple of int
        Node indices of each cell (default: one cell with all nodes).
    delta : (n_cells,) array
        Spectral-norm radius of an unstructured remainder of each cell (default zeros).
    description : str
    entries : (n_cells, nu, nv) array or None
        Entry bounds ``D`` of a structured remainder ``U Θ Vr`` per cell (module docstring).
    U : (n, nu) array or None
    V : (nv, n) array or None
        The maps ``U`` and ``Vr`` of the structured remainder.
    """

    matrices: np.ndarray
    cells: tuple = ()
    delta: np.ndarray = None
    description: str = "polytope"
    entries: np.ndarray | None = None
    U: np.ndarray | None = None
    V: np.ndarray | None = None

    def __post_init__(self):
        mats = np.asarray(self.matrices, dtype=float)
        if mats.ndim == 2:
            mats = mats[None]
        if mats.ndim != 3 or mats.shape[1] != mats.shape[2] or mats.shape[0] == 0:
            raise DimensionError(
                f"MatrixSet.matrices has shape {mats.shape}, expected (N, n, n) with N >= 1 square matrices"
            )
        if not np.isfinite(mats).all():
            raise DimensionError("MatrixSet.matrices contains NaN or inf; check the closed-loop matrices")
        N = mats.shape[0]
        cells = tuple(tuple(int(i) for i in c) for c in self.cells) or (tuple(range(N)),)
        for c in cells:
            if not c or min(c) < 0 or max(c) >= N:
                raise DimensionError(f"MatrixSet cell {c} refers to nodes outside 0..{N - 1}")
        delta = np.zeros(len(cells)) if self.delta is None else np.asarray(self.delta, dtype=float).reshape(-1)
        if delta.shape != (len(cells),) or (delta < 0).any() or not np.isfinite(delta).all():
            raise DimensionError(
                f"MatrixSet.delta must be {len(cells)} finite non-negative radii (one per cell), got {delta!r:.80}"
            )
        object.__setattr__(self, "matrices", readonly(mats))
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "delta", readonly(delta))
        if self.entries is not None:
            n = mats.shape[1]
            E = np.asarray(self.entries, dtype=float)
            U = np.asarray(self.U, dtype=float)
            V = np.asarray(self.V, dtype=float)
            if (E.ndim != 3 or E.shape[0] != len(cells) or U.shape != (n, E.shape[1]) or V.shape != (E.shape[2], n)
                    or (E < 0).any() or not (np.isfinite(E).all() and np.isfinite(U).all() and np.isfinite(V).all())):
                raise DimensionError(
                    f"MatrixSet structured remainder: need entries (n_cells={len(cells)}, nu, nv) >= 0, U ({n}, nu), "
                    f"V (nv, {n}); got {E.shape}, {U.shape}, {V.shape}"
                )
            object.__setattr__(self, "entries", readonly(E))
            object.__setattr__(self, "U", readonly(U))
            object.__setattr__(self, "V", readonly(V))

    @property
    def n(self) -> int:
        return self.matrices.shape[1]

    @property
    def size(self) -> int:
        return self.matrices.shape[0]

    @property
    def structured(self) -> bool:
        return self.entries is not None

    @property
    def node_delta(self) -> np.ndarray:
        """``δ_i = max over cells containing node i of δ_c`` (0 for nodes in no cell)."""
        out = np.zeros(self.size)
        for c, d in zip(self.cells, self.delta):
            idx = np.array(c)
            out[idx] = np.maximum(out[idx], d)
        return out

    @property
    def node_entries(self) -> np.ndarray | None:
        """``D_i`` = entrywise max over the cells containing node i (structured remainder), (N, nu, nv)."""
        if self.entries is None:
            return None
        return node_entry_bounds(self.entries, self.cells, self.size)

    def spectral_radii(self) -> np.ndarray:
        return np.array([max(abs(np.linalg.eigvals(A))) for A in self.matrices])


def node_entry_bounds(entries: np.ndarray, cells: Sequence[Sequence[int]], N: int) -> np.ndarray:
    """Entrywise max of the cell bounds over the cells containing each node, (N, nu, nv)."""
    entries = np.asarray(entries, dtype=float)
    out = np.zeros((N,) + entries.shape[1:])
    for c, E in zip(cells, entries):
        idx = np.array(c)
        out[idx] = np.maximum(out[idx], E[None])
    return out



@dataclass(frozen=True)
class Cover:
    """The sound cover of the closed loop over a box (module docstring).

    Attributes
    ----------
    lift : Lift
    counts : tuple of int
        Grid nodes per φ.
    nodes : (N, r) array of φ points
    cells : tuple of tuples of node indices
    entries : (n_cells, n, ncl) array
        Entrywise remainder bound per cell (original coordinates, plant rows).
    matrices : (N, nr, nr) array
        Certificate matrices ``R V⊥ᵀ T A_cl T⁻¹ V⊥ R⁻¹`` at the nodes.
    full_matrices : (N, ncl, ncl) array
        ``closed_loop_matrix`` at the nodes (original coordinates).
    scaling : (ncl,) array
        ``T = diag(scaling)`` (plant states, then controller states), powers of two.
    basis : (ncl, nr) array, V⊥ (identity if nothing was deflated)
    lyapunov_transform : (nr, nr) array R
    deflated : (ncl, k) array, the removed invariant unit-circle directions (scaled coordinates)
    deflation_proof : str
    structure_residual : float
    deflated_per_drive : bool
        The k > 1 deflated directions are one constant offset per drive (:func:`rational_basis`).
    components : dict
        ``dim_scores`` (weighted share of each φ_j in the remainder, for refinement), ``kappa_R``, ...
    argument : str
    """

    lift: Lift
    counts: tuple
    nodes: np.ndarray
    cells: tuple
    entries: np.ndarray
    matrices: np.ndarray
    full_matrices: np.ndarray
    scaling: np.ndarray
    basis: np.ndarray
    lyapunov_transform: np.ndarray
    deflated: np.ndarray
    deflation_proof: str
    structure_residual: float
    components: dict
    argument: str = ARGUMENT
    deflated_per_drive: bool = False

    @property
    def scope(self) -> str:
        """What the certificate matrices are about: the full state, or the motion relative to the deflated
        z = 1 directions (:func:`relative_scope`)."""
        k = self.deflated.shape[1]
        return relative_scope(k, per_drive=self.deflated_per_drive) if k else "the full closed-loop state"

    @property
    def box(self) -> Box:
        return self.lift.theta_box

    @property
    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """``(U, Vr)`` of :func:`remainder_maps`."""
        return remainder_maps(self.lift.n, self.scaling, self.basis, self.lyapunov_transform)

    @property
    def delta(self) -> np.ndarray:
        """Spectral norm of the entry-bound matrix per cell (an upper bound of ``‖Δ‖₂``; for reports)."""
        return np.array([np.linalg.norm(E, 2) for E in self.entries])

    def matrix_set(self) -> MatrixSet:
        U, Vr = self.maps
        return MatrixSet(self.matrices, self.cells, description=f"phi-grid {list(self.counts)}",
                         entries=self.entries, U=U, V=Vr)


def _box_invariance_text(W: list, results: list, res_c: float, per_drive: bool) -> str:
    k = len(W)
    detail = "; ".join(d.removeprefix("rational identity proven exactly: ") for _, d in results)
    if k == 1:
        which = f"[x0; u0] = {vector_text(W[0])}"
        head = "the invariant zero z = 1 (a constant offset that no sensor sees)"
        held, eig = "u0", "v = [x0; xc0] is an eigenvector"
    else:
        which = (f"each of the {k} directions [x0; u0] = {', '.join(vector_text(w) for w in W)} "
                 f"({offsets_text(per_drive)})")
        head = f"the invariant zero z = 1 {k} times ({k} constant offsets that no sensor sees)"
        held, eig = "each u0", f"the {k} directions v = [x0; xc0] are independent eigenvectors"
    return (
        f"A_c(theta) x0 + B_c(theta) u0 = 0 and C(theta) x0 = 0 identically on the physical box for {which}, with "
        f"the fixed parameters at the decimal values of the problem file (a rational identity in the box parameters, "
        f"proven exactly{' for each' if k > 1 else ''}: {detail}), so e^(X) [x0; u0] = [x0; u0] at every point of "
        f"the box: {head}. The controller holds {held} with zero error at its steady state xc0 (residual max "
        f"|Ak xc0 - xc0| = {res_c:.1e}), so {eig} for z = 1 at every point of the box and span(V0) is invariant there "
        f"(z = 1 semisimple on it). A node of the phi-box need not be a physical plant (its ratios vary "
        f"independently), and there span(V0) need not be invariant: the quotient Ã = V⊥ᵀ A_cl V⊥ is certified on "
        f"the whole phi-box, and at every physical point, where span(V0) is invariant, the spectrum is "
        f"{{1 ({k}x)}} ∪ λ(Ã). The cover's floating-point matrices carry the decimal values rounded to double "
        f"precision (the residual below is what the rounding leaves; the remainder bounds carry an absolute floor "
        f"of {ROUNDING_FLOOR:g} per entry)"
    )


def balancing(A: np.ndarray) -> np.ndarray:
    """Power-of-two diagonal scaling T with ``T A T⁻¹`` balanced (exact in floating point)."""
    if A.size == 0:
        return np.ones(0)
    _, (s, _) = sla.matrix_balance(A, permute=False, separate=True)
    s = np.clip(s, 2.0**-30, 2.0**30)
    return 1.0 / s


def lyapunov_coordinates(A: np.ndarray, *, kappa_max: float = 1e8) -> np.ndarray:
    """R with ``A^T P0 A - P0 = -I``, ``P0 = Rᵀ R`` (scaled to ‖R‖ = 1); identity if A is not Schur.

    In ``x' = R x`` the mean node matrix is a contraction, which keeps the LMI margins O(1 - ρ) instead of
    O((1 - ρ)/κ): only the numerics change, the remainder maps carry R exactly.
    """
    k = A.shape[0]
    if k == 0 or max(abs(np.linalg.eigvals(A))) >= 1 - 1e-9:
        return np.eye(k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        P0 = sla.solve_discrete_lyapunov(A.T, np.eye(k))
    P0 = 0.5 * (P0 + P0.T)
    if not np.isfinite(P0).all():
        return np.eye(k)
    try:
        R = np.linalg.cholesky(P0 / np.linalg.norm(P0, 2)).T
    except np.linalg.LinAlgError:
        return np.eye(k)
    if np.linalg.cond(R) > kappa_max:
        return np.eye(k)
    return R


def ratio_parameters(lift: Lift) -> dict:
    """How many ratios φ of the lift each physical box parameter enters (``name -> count``, largest first)."""
    tb = lift.theta_box
    if not lift.basis or not tb.d:
        return {}
    sp = lift._phi_fun.sparsity_jac(0, 0)
    J = np.array(ca.DM(sp, 1)).reshape(lift.box.d, tb.d) != 0
    counts = {nm: int(J[:, j].sum()) for j, nm in enumerate(tb.names)}
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def cover_bytes(lift: Lift, counts: Sequence[int], ncl: int) -> int:
    """Estimated peak bytes of :func:`cover_box` on ``counts`` for a loop of ``ncl`` states: the grid
    (:func:`studio.box.grid_bytes`), three stacks of node matrices and, per cell, the remainder arrays (the
    centre values, the variation majorant, their sum and the per-ratio terms, each (r, n, ncl)) and the LMIs
    (:func:`lmi_bytes`)."""
    _, N, Nc = grid_shape(lift.box, counts)
    r, n = lift.box.d, lift.n
    return (grid_bytes(lift.box, counts) + 8 * (3 * N * ncl * ncl + 5 * Nc * r * n * ncl + Nc * n * ncl)
            + lmi_bytes(N, ncl))


def lmi_bytes(nodes: int, ncl: int) -> int:
    """Estimated peak bytes of the multiplier LMIs on a cover of ``nodes`` nodes (cvxpy's canonicalisation of one
    ``2 ncl`` block per node with its own Lyapunov matrix; measured 2.6 GB for 512 nodes of a 14-state loop)."""
    return 200 * 2**20 + 32 * nodes * (2 * ncl) ** 2 * ncl * ncl


def size_error(lift: Lift, counts: Sequence[int], need: int, budget: int, *, what: str = "the cover") -> DesignError:
    """The :class:`DesignError` of a box out of reach: the size asked, the budget, and what would make it feasible
    (which parameters enter most ratios)."""
    _, N, _ = grid_shape(lift.box, counts)
    r = lift.box.d
    per = ratio_parameters(lift)
    coords = "coordinates psi" if lift.multi_affine else "ratios phi"
    share = ", ".join(f"{k} enters {v}" for k, v in per.items() if v)
    top = [k for k, v in per.items() if v == max(per.values(), default=0)] if per else []
    return DesignError(
        f"{what} of the box is out of reach: {N:.3g} nodes ({r} {coords} of the exact lift, node counts "
        f"{list(counts)}) would need about {need / 2**30:.3g} GB, more than the {budget / 2**30:.3g} GB allowed. "
        f"The node count grows with the number of {coords} (2 nodes each), not with the ranges: "
        f"{share or 'none'}. "
        f"To make it feasible, hold {' or '.join(top) or 'a parameter'} at its model value (remove it from "
        f"[parameters.box]; the verification points still cover it), or certify a box with fewer uncertain "
        f"parameters; a smaller range only reduces the refinement"
    )


def check_cover_size(lift: Lift, counts: Sequence[int], ncl: int, *, what: str = "the cover") -> None:
    """Raise :func:`size_error` if :func:`cover_bytes` exceeds :func:`studio.box.memory_budget`."""
    need, budget = cover_bytes(lift, counts, ncl), memory_budget()
    if need > budget:
        raise size_error(lift, counts, need, budget, what=what)


def cover_box(
    plant: SymbolicPlant,
    Ts: float,
    box: Box,
    controller: Controller,
    *,
    closed_loop: Callable,
    counts: Sequence[int] | None = None,
    lift: Lift | None = None,
    deflate: bool = True,
    conditioning: bool = True,
) -> Cover:
    """Build the sound cover of the closed loop over ``box`` (module docstring).

    Parameters
    ----------
    plant : studio.plant.SymbolicPlant
    Ts : float
    box : Box (physical parameters)
    controller : object with ``Ak, Bk, Ck, Dk`` (e_y -> u_fb, discrete)
    closed_loop : callable ``(A, B, C, controller) -> A_cl``
        ``studio.loop.closed_loop_matrix`` (the function the simulator uses).
    counts : grid nodes per φ (default 2 each).
    lift : a precomputed :func:`affine_lift` of ``box`` (else computed).
    deflate : remove a common unit-circle mode if it is proven invariant (step 4).
    conditioning : use Lyapunov coordinates R of the mean node matrix (step 5); else R = I.
    """
    Ak, Bk, Ck, Dk = _controller_mats(controller)
    lift = lift if lift is not None else affine_lift(plant, box, Ts)
    pbox = lift.box
    counts = [2] * pbox.d if counts is None else [int(k) for k in counts]
    check_cover_size(lift, counts, lift.n + Ak.shape[0])
    nodes, cells, clo, chi = grid_cells(pbox, counts)
    fulls, resid = [], 0.0
    for ph in nodes:
        Ac, Bc, C = lift.matrices(ph)
        Ad, Bd = zoh(Ac, Bc, Ts)
        Acl = np.asarray(closed_loop(Ad, Bd, C, controller), dtype=float)
        resid = max(resid, loop_structure_residual(Acl, Ad, Bd, C, Ak, Bk, Ck, Dk))
        fulls.append(Acl)
    if resid > 1e-10:
        raise StudioError(
            f"closed_loop_matrix differs from [[A + B Dk C, B Ck], [Bk C, Ak]] by {resid:.2e} (relative); "
            f"the cover needs the state order [plant; controller] with u = u_ff + Ck xc + Dk e_y"
        )
    fulls = np.array(fulls)
    n = lift.n
    K = {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk}
    entries, terms = entry_bounds(lift, clo, chi, K)
    T = balancing(fulls.mean(axis=0))
    scaled = T[None, :, None] * fulls / T[None, None, :]
    ncl = fulls.shape[1]
    basis = np.eye(ncl)
    V0 = np.zeros((ncl, 0))
    proof = "no common unit-circle eigenvector at the nodes: nothing deflated"
    per_drive = False
    if deflate:
        V0, proof, per_drive = _deflation(plant, box, lift, scaled, T, controller, closed_loop, Ak, Ck, Dk)
        k = V0.shape[1]
        if k:
            Q, _ = np.linalg.qr(np.hstack([V0, np.eye(ncl)]))
            basis = Q[:, k:ncl]
    mats = np.einsum("ji,njk,kl->nil", basis, scaled, basis)
    R = lyapunov_coordinates(mats.mean(axis=0)) if conditioning else np.eye(mats.shape[1])
    mats = R[None] @ mats @ np.linalg.inv(R)[None]
    U, Vr = remainder_maps(n, T, basis, R)
    w = np.linalg.norm(U, axis=0)[:, None] * np.linalg.norm(Vr, axis=1)[None, :]  # (n, ncl) sensitivity proxy
    scores = (terms * w[None, None]).sum(axis=(2, 3)).max(axis=0) if len(cells) else np.zeros(pbox.d)
    comps = {
        "kappa_R": float(np.linalg.cond(R)) if R.size else 1.0,
        "dim_scores": scores.tolist(),
        "entry_max": float(entries.max(initial=0.0)),
        "delta_norm_max": float(max((np.linalg.norm(E, 2) for E in entries), default=0.0)),
    }
    return Cover(
        lift=lift,
        counts=tuple(counts),
        nodes=readonly(nodes),
        cells=tuple(cells),
        entries=readonly(entries),
        matrices=readonly(mats),
        full_matrices=readonly(fulls),
        scaling=readonly(T),
        basis=readonly(basis),
        lyapunov_transform=readonly(R),
        deflated=readonly(V0),
        deflation_proof=proof,
        structure_residual=resid,
        components=comps,
        deflated_per_drive=per_drive,
    )


def _deflation(plant, box: Box, lift: Lift, scaled: np.ndarray, T: np.ndarray, controller, closed_loop, Ak, Ck, Dk):
    """Step 4 of the module docstring: the proven invariant z = 1 directions ``V0`` (scaled coordinates,
    orthonormal, (ncl, k)), the proof text, and whether they are one per drive.

    First the common eigenspace for 1 of the node matrices, proven on the whole φ-box through the exact lift
    (:func:`prove_invariance`); if the physical box has more common directions (the φ-box treats ratios such
    as ``c_w/m_w`` and ``(c_c + c_w)/m_w`` as independent, so a direction invariant for every physical plant
    need not be one at its nodes), each direction of a rational basis of that eigenspace is proven on the
    physical box (:func:`prove_invariance_on_box`), and the proven ones are deflated if they are more.
    """
    ncl = scaled.shape[1]
    V0 = np.zeros((ncl, 0))
    per_drive = False
    V = unit_circle_subspace(scaled, 1e-9)
    proof = "no common unit-circle eigenvector at the nodes: nothing deflated"
    if V.shape[1]:
        ok, proof = prove_invariance(lift, V / T[:, None] if V.shape[1] > 1 else V[:, 0] / T, Ak, Ck, Dk)
        if ok:
            V0 = V
            res = max(float(np.linalg.norm(M @ V0 - V0)) for M in scaled)
            what = "v - v" if V.shape[1] == 1 else "V0 - V0"
            proof += f"; floating-point residual max |A_cl {what}| over the nodes = {res:.1e}"
            if V.shape[1] > 1:
                per_drive = directions(lift, V / T[:, None], Ck, Dk)[2]

    pts = physical_points(box)
    phys = []
    for th in pts:
        Ac, Bc, C = plant.matrices(box.params(th))
        Ad, Bd = zoh(Ac, Bc, lift.Ts)
        phys.append(np.asarray(closed_loop(Ad, Bd, C, controller), dtype=float))
    phys = T[None, :, None] * np.array(phys) / T[None, None, :]
    Vp = unit_circle_subspace(phys, 1e-9)
    if Vp.shape[1] <= V0.shape[1]:
        return V0, proof, per_drive
    W, results, why, pd = prove_invariance_on_box(plant, box, lift, Vp / T[:, None], Ak, Ck, Dk)
    keep = [j for j, (ok, _) in enumerate(results) if ok]
    if W is not None and keep and len(keep) < len(W):
        # the proven part of the eigenspace: its directions, re-derived as the checker will
        P = plant_parts(lift, Vp / T[:, None], Ck, Dk)
        G = np.linalg.lstsq(P, np.array([[float(f) for f in W[j]] for j in keep]).T, rcond=None)[0]
        Vp, _ = np.linalg.qr(Vp @ G)
        W, results, why, pd = prove_invariance_on_box(plant, box, lift, Vp / T[:, None], Ak, Ck, Dk)
        keep = [j for j, (ok, _) in enumerate(results) if ok]
    if W is None or len(keep) < len(W) or len(keep) <= V0.shape[1]:
        if not V0.shape[1]:
            bad = why if W is None else next(d for ok, d in results if not ok)
            proof += f"; on the physical box ({Vp.shape[1]} common unit-circle directions): {bad}"
        return V0, proof, per_drive
    res_c = controller_residual(lift, Vp / T[:, None], Ak)
    res = max(float(np.linalg.norm(M @ Vp - Vp)) for M in phys)
    proof = (_box_invariance_text(W, results, res_c, pd) + f"; floating-point residual max |A_cl V0 - V0| at "
             f"{len(pts)} physical points (nominal, each parameter at its bounds, lowest and highest corner) = "
             f"{res:.1e}")
    return Vp, proof, pd
