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

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from .box import Box, grid_cells
from .discretize import readonly, zoh
from .errors import DimensionError, ProblemError, StudioError
from .invariance import (
    controller_residual,
    directions,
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
from .symbolic import IntervalUnsupported, interval_eval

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

    def matrices(self, phi: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A_c, B_c, C)`` at a point φ of the lifted box."""
        phi = np.asarray(phi, dtype=float)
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


def affine_lift(plant: SymbolicPlant, box: Box, Ts: float, *, seed: int = 0) -> Lift:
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
    # exact proof that v(θ) = full @ [1; φ(θ)] for every θ
    phis = ca.vertcat(*[v[e] for e in basis]) if r else ca.SX(0, 1)
    resid = v - ca.mtimes(ca.DM(full), ca.vertcat(ca.SX(1), phis))
    ok, detail = rational_identity(ca.Function("lift_residual", [th], [ca.densify(resid)]), box)
    if not ok:
        raise IntervalUnsupported(f"the affine lift of the plant could not be proven exactly: {detail}")
    names = tuple(str(v[e]) for e in basis)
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
    Xk = np.array([unvec(full[:, 1 + k])[0] for k in range(r)]).reshape(r, q, q)
    Ck = np.array([unvec(full[:, 1 + k])[1] for k in range(r)]).reshape(r, p, n)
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
        proof=f"[A_c, B_c, C] affine in phi = {list(names)}; {detail}; phi-box = interval hull of the physical box",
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
    center = _center_data(lift, mid, controller_mats)
    var = _majorant_variation(lift, mid, h, controller_mats)
    # floating point: the centre values are exact to ~1e-15 relative; inflate generously
    sup = np.abs(center) * (1 + 1e-9) + var * (1 + 1e-9)
    sup = sup + 1e-13 * np.abs(center).max(axis=(2, 3), initial=0.0)[:, :, None, None]
    terms = (h**2 / 8.0)[:, :, None, None] * sup
    # plus an absolute floor for the rounding of the node matrices themselves (ZOH by expm, ~1e-15)
    return terms.sum(axis=1) * (1 + 1e-12) + ROUNDING_FLOOR, terms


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
