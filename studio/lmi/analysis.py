"""Robust stability analysis of a set of matrices by LMIs (docs/methods.md §2.1, §2.2, §2.8).

The set is a :class:`MatrixSet`: matrices ``A_i`` (nodes) grouped into *cells*; every matrix the set
stands for lies, for some cell ``c``, in ``conv{A_i : i in c} + {Δ : ‖Δ‖₂ <= δ_c}`` (unstructured
remainder) or in ``conv{A_i : i in c} + {U Θ Vr : |Θ| <= D_c entrywise}`` (structured remainder, below).
A plain polytope is one cell with ``δ = 0``; :func:`studio.cover.cover_box` builds cells with a
structured remainder that cover a whole parameter box (the sampled matrices are not affine in the
physical parameters, docs/methods.md §2.8).

Two certificates, both in Schur / slack form (affine in the data, DPP in the rate):

* quadratic stability (QS, §2.1), one ``P`` for all nodes, normalised ``P ⪯ I``::

      M_i = [[ρ P, A_iᵀ P], [P A_i, ρ P]] ⪰ (δ_i + t) I        ⇔  A_iᵀ P A_i ⪯ ρ² P  (with margin)

* parameter-dependent Lyapunov function (PDLF, de Oliveira–Bernussou–Geromel 1999, §2.2), one ``P_i`` per
  node and a common slack ``G``, normalised ``‖G‖₂ <= 1``::

      M_i = [[ρ P_i, A_i G], [Gᵀ A_iᵀ, ρ (G + Gᵀ - P_i)]] ⪰ (δ_i + t) I

Why the remainder is covered: for ``A = Σ α_i A_i + Δ`` (α in the simplex of one cell), the LMI matrix
of ``A`` with ``P(α) = Σ α_i P_i`` is ``Σ α_i M_i + [[0, ΔG], [(ΔG)ᵀ, 0]]`` (QS: ``ΔᵀP``), whose
perturbation has norm ``<= δ ‖G‖₂`` (``δ ‖P‖₂``). So ``λ_min(M_i) > δ_c ‖G‖₂`` at the nodes of the cell
proves ``[[ρP, AG], [·, ρ(G+Gᵀ-P)]] ≻ 0``, hence ``A/ρ`` Schur, i.e. every eigenvalue of every matrix of
the set has modulus ``< ρ``. ``δ_i`` is the largest ``δ_c`` over the cells that contain node ``i``.

**Structured remainder** (what :func:`studio.cover.cover_box` produces). The remainder of a cell is
``Δ = U Θ Vr`` with fixed maps U (nr × nu), Vr (nv × nr) and an unknown Θ whose entries are bounded,
``|Θ_ab| <= D_ab`` (``D`` per node: the largest bound of the cells containing it). Instead of a norm bound
of Δ, row multipliers ``ℓ ∈ R^nu`` and column multipliers ``λ ∈ R^nv`` (per node) are used
(S-procedure)::

    PDLF:  [[M_i - Ū diag(ℓ_i) Ūᵀ, V̄ᵀ], [V̄, diag(λ_i)]] ⪰ t I,   diag(ℓ_i) ⪰ D_i diag(λ_i) D_iᵀ
           Ū = [U; 0], V̄ = [0, Vr G]
    QS:    [[M_i - V̄ᵀ diag(λ_i) V̄, Ū], [Ūᵀ, diag(ℓ_i)]] ⪰ t I,   diag(λ_i) ⪰ D_iᵀ diag(ℓ_i) D_i
           Ū = [0; P U], V̄ = [Vr, 0]

Why this covers every Θ: for ``|Θ| <= D`` entrywise and any vector x,
``xᵀ Θ diag(λ) Θᵀ x <= |x|ᵀ D diag(λ) Dᵀ |x| <= |x|ᵀ diag(ℓ) |x| = xᵀ diag(ℓ) x``, hence
``[[diag(ℓ), -Θ], [-Θᵀ, diag(λ)⁻¹]] ⪰ 0`` and ``ŪΘV̄ + (ŪΘV̄)ᵀ ⪯ Ū diag(ℓ) Ūᵀ + V̄ᵀ diag(λ)⁻¹ V̄``, which the
first LMI dominates (Schur complement). Within a cell all these conditions are affine in
``(M_i, ℓ_i, λ_i)`` for the common G (PDLF) or P (QS), and the side condition survives the convex
combination because ``D_cell <= D_i`` entrywise (the same |x| argument), so the LMI at every point of the
cell holds with ``P(α) = Σ α_i P_i``, ``ℓ(α)``, ``λ(α)``.

Solver status is evidence, not a verdict: only ``'optimal'`` is accepted and every solution is re-checked
in NumPy with the exact inequality above (:func:`lmi_blocks`, :func:`recheck`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from ..certificate import CHECK_TOL
from ..cover import MatrixSet, node_entry_bounds
from ..discretize import readonly
from ..errors import InfeasibleError, ProblemError
from ._solve import SolveRecord, solve

__all__ = [
    "MatrixSet",
    "LMIResult",
    "RateResult",
    "MarginResult",
    "lmi_blocks",
    "structured_blocks",
    "structured_blocks_batch",
    "node_entry_bounds",
    "recheck",
    "lyapunov_lmi",
    "precompile",
    "best_rate",
    "parameter_margin",
    "METHODS",
    "SCALINGS",
]

METHODS = ("qs", "pdlf")


def _method_error(method) -> ProblemError:
    return ProblemError(
        f"unknown LMI method {method!r}; expected one of {METHODS} ('qs': one Lyapunov matrix for the whole set, "
        f"'pdlf': one per node with a common slack, less conservative); set `method` (CLI: --method) accordingly"
    )


DEFAULT_MARGIN = 1e-7
"""Margin ``t >= margin`` asked of the solver (LMIs are normalised, so entries are O(1))."""


@dataclass(frozen=True)
class LMIResult:
    """One LMI test at one rate.

    Attributes
    ----------
    method : ``'qs'`` or ``'pdlf'``
    rate : float
        The ρ tested: if ``feasible``, every matrix of the set has spectral radius ``< rate``.
    feasible : bool
        Solver status ``'optimal'`` *and* ``t >= margin`` *and* the NumPy re-check passed.
    record : SolveRecord
    t : float or None
        The solver's margin (objective).
    P : tuple of (n, n) arrays
        QS: one matrix; PDLF: one per node.
    G : (n, n) array or None
        PDLF slack.
    slack : (N,) array or None
        NumPy re-check per node: unstructured ``λ_min(M_i) - δ_i ‖G‖₂`` (QS: ``‖P‖₂``); structured the
        smallest eigenvalue of the multiplier LMI (and ``-inf`` where the side condition fails); all must be
        ``>= CHECK_TOL``.
    reason : str
        Why it is not feasible (empty if it is).
    ell, lam : (N, nu), (N, nv) arrays or None
        Row and column multipliers of the structured remainder (module docstring).
    solved_rate : float or None
    """

    method: str
    rate: float
    feasible: bool
    record: SolveRecord
    t: float | None = None
    P: tuple = ()
    G: np.ndarray | None = None
    slack: np.ndarray | None = None
    reason: str = ""
    ell: np.ndarray | None = None
    lam: np.ndarray | None = None
    solved_rate: float | None = None
    """The rate the solver was run at, if the variables were re-verified (NumPy) at a lower ``rate``."""


@dataclass(frozen=True)
class RateResult:
    """Best certified rate ρ* by bisection (docs/methods.md §2.1 "decay-rate margin").

    ``rate`` is None if nothing up to ``rate_max`` was certified. ``lower`` is the largest rate tested
    without a proof (or the largest node spectral radius, a necessary bound). ``result`` is the LMI
    solution at ``rate``.
    """

    method: str
    rate: float | None
    lower: float
    result: LMIResult | None
    n_solves: int
    compile_time: float
    solve_time: float
    total_time: float
    statuses: tuple = ()


@dataclass(frozen=True)
class MarginResult:
    """Parameter margin γ* by bisection: the set ``set_of_gamma(γ)`` is certified at ``rate`` for γ = ``gamma``.

    ``gamma`` is None if even the smallest γ tried failed; ``capped`` says γ* reached ``gamma_max``
    (so the true margin is at least that). ``upper`` is the smallest γ tried without a proof.
    """

    gamma: float | None
    upper: float | None
    rate: float
    method: str
    capped: bool
    result: LMIResult | None
    matrix_set: MatrixSet | None
    n_solves: int
    total_time: float


def lmi_blocks(method: str, matrices: Sequence[np.ndarray], rate: float, P: Sequence[np.ndarray],
               G: Sequence[np.ndarray] | None = None) -> list:
    """The LMI matrices ``M_i`` of the module docstring, in NumPy (symmetrised)."""
    out = []
    for i, A in enumerate(np.asarray(matrices, dtype=float)):
        if method == "qs":
            Pm = P[0]
            M = np.block([[rate * Pm, A.T @ Pm], [Pm @ A, rate * Pm]])
        elif method == "pdlf":
            Pi = P[i]
            M = np.block([[rate * Pi, A @ G], [G.T @ A.T, rate * (G + G.T - Pi)]])
        else:
            raise _method_error(method)
        out.append(0.5 * (M + M.T))
    return out


def structured_blocks(method: str, A: np.ndarray, rate: float, P: np.ndarray, G: np.ndarray | None, U: np.ndarray,
                      V: np.ndarray, D: np.ndarray, ell: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(big, side)`` of the structured-remainder LMIs of one node (module docstring), in NumPy.

    ``P`` is the node's Lyapunov matrix (QS: the common one), ``D`` the node's entry bounds (nu, nv).
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    nu, nv = np.shape(D)
    if method == "pdlf":
        M = np.block([[rate * P, A @ G], [G.T @ A.T, rate * (G + G.T - P)]])
        Ub = np.vstack([U, np.zeros((n, nu))])
        Vb = np.hstack([np.zeros((nv, n)), V @ G])
        big = np.block([[M - (Ub * ell[None, :]) @ Ub.T, Vb.T], [Vb, np.diag(lam)]])
        side = np.diag(ell) - (D * lam[None, :]) @ D.T
    elif method == "qs":
        M = np.block([[rate * P, A.T @ P], [P @ A, rate * P]])
        Ub = np.vstack([np.zeros((n, nu)), P @ U])
        Vb = np.hstack([V, np.zeros((nv, n))])
        big = np.block([[M - (Vb.T * lam[None, :]) @ Vb, Ub], [Ub.T, np.diag(ell)]])
        side = np.diag(lam) - (D.T * ell[None, :]) @ D
    else:
        raise _method_error(method)
    return 0.5 * (big + big.T), 0.5 * (side + side.T)


def structured_blocks_batch(method: str, mats: np.ndarray, rate: float, P: np.ndarray, G: np.ndarray | None,
                            U: np.ndarray, V: np.ndarray, D: np.ndarray, ell: np.ndarray,
                            lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`structured_blocks` of every node at once: ``(big, side)`` of shapes (N, k, k) and (N, s, s).

    ``P`` holds the node matrices (PDLF) or the one common matrix (QS); ``D`` is (N, nu, nv), ``ell``
    (N, nu), ``lam`` (N, nv). The same formulas as :func:`structured_blocks`, batched in NumPy (the re-check
    runs after every solve and inside the solver-free rate descent, so it is on the hot path).
    """
    A = np.asarray(mats, dtype=float)
    N, n, _ = A.shape
    D = np.asarray(D, dtype=float)
    nu, nv = D.shape[1:]
    ell = np.asarray(ell, dtype=float).reshape(N, nu)
    lam = np.asarray(lam, dtype=float).reshape(N, nv)
    U = np.asarray(U, dtype=float)
    V = np.asarray(V, dtype=float)
    if method == "pdlf":
        Pn = np.asarray(P, dtype=float).reshape(N, n, n)
        G = np.asarray(G, dtype=float)
        k = 2 * n + nv
        big = np.zeros((N, k, k))
        AG = A @ G
        VG = V @ G
        big[:, :n, :n] = rate * Pn - np.einsum("ia,na,ja->nij", U, ell, U)
        big[:, :n, n : 2 * n] = AG
        big[:, n : 2 * n, :n] = AG.transpose(0, 2, 1)
        big[:, n : 2 * n, n : 2 * n] = rate * ((G + G.T)[None] - Pn)
        big[:, n : 2 * n, 2 * n :] = VG.T[None]
        big[:, 2 * n :, n : 2 * n] = VG[None]
        big[:, 2 * n :, 2 * n :] = lam[:, :, None] * np.eye(nv)[None]
        side = ell[:, :, None] * np.eye(nu)[None] - np.einsum("nab,nb,ncb->nac", D, lam, D)
    elif method == "qs":
        Pc = np.asarray(P[0], dtype=float)
        k = 2 * n + nu
        big = np.zeros((N, k, k))
        PA = Pc[None] @ A
        PU = Pc @ U
        big[:, :n, :n] = rate * Pc[None] - np.einsum("bi,nb,bj->nij", V, lam, V)
        big[:, :n, n : 2 * n] = PA.transpose(0, 2, 1)
        big[:, n : 2 * n, :n] = PA
        big[:, n : 2 * n, n : 2 * n] = rate * Pc[None]
        big[:, n : 2 * n, 2 * n :] = PU[None]
        big[:, 2 * n :, n : 2 * n] = PU.T[None]
        big[:, 2 * n :, 2 * n :] = ell[:, :, None] * np.eye(nu)[None]
        side = lam[:, :, None] * np.eye(nv)[None] - np.einsum("nab,na,nac->nbc", D, ell, D)
    else:
        raise _method_error(method)
    return 0.5 * (big + big.transpose(0, 2, 1)), 0.5 * (side + side.transpose(0, 2, 1))


def _lowest(stack: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of each symmetric matrix of a (N, k, k) stack (0 for k = 0)."""
    if stack.shape[-1] == 0:
        return np.zeros(stack.shape[0])
    return np.linalg.eigvalsh(stack)[:, 0]


def recheck(method: str, mset: MatrixSet, rate: float, P: np.ndarray, G: np.ndarray | None = None,
            ell: np.ndarray | None = None, lam: np.ndarray | None = None) -> np.ndarray:
    """NumPy re-check per node; a proof needs all values ``>= CHECK_TOL`` (see :class:`LMIResult`.slack).

    Batched over the nodes; ``tests/test_lmi.py`` compares it with the node-by-node
    :func:`structured_blocks`, and :mod:`studio.certificate` re-checks every proof independently.
    """
    if method not in METHODS:
        raise _method_error(method)
    if mset.structured:
        big, side = structured_blocks_batch(method, mset.matrices, rate, P, G, mset.U, mset.V, mset.node_entries,
                                            ell, lam)
        return np.where(_lowest(side) >= 0.0, _lowest(big), -np.inf)
    norm = float(np.linalg.norm(P[0] if method == "qs" else G, 2))
    blocks = np.array(lmi_blocks(method, mset.matrices, rate, P, G))
    return _lowest(blocks) - mset.node_delta * norm


class _Compiled:
    """A parametrised cvxpy problem for N nodes of size n (DPP: re-solves without re-compiling)."""

    def __init__(self, method: str, N: int, n: int):
        self.method = method
        self.structured = False
        self.rate = cp.Parameter(nonneg=True, name="rate")
        self.A = [cp.Parameter((n, n), name=f"A{i}") for i in range(N)]
        self.delta = [cp.Parameter(nonneg=True, name=f"delta{i}") for i in range(N)]
        self.t = cp.Variable(name="t")
        self.ell = self.lam = None
        I2 = np.eye(2 * n)
        cons = [self.t <= 1.0]
        if method == "qs":
            self.P = [cp.Variable((n, n), symmetric=True, name="P")]
            self.G = None
            P = self.P[0]
            cons.append(P << np.eye(n))
            for A, d in zip(self.A, self.delta):
                M = cp.bmat([[self.rate * P, A.T @ P], [P @ A, self.rate * P]])
                cons.append(0.5 * (M + M.T) >> (d + self.t) * I2)
        elif method == "pdlf":
            self.P = [cp.Variable((n, n), symmetric=True, name=f"P{i}") for i in range(N)]
            self.G = cp.Variable((n, n), name="G")
            G = self.G
            In = np.eye(n)
            Gn = cp.bmat([[In, G], [G.T, In]])
            cons.append(0.5 * (Gn + Gn.T) >> 0)
            for A, d, P in zip(self.A, self.delta, self.P):
                M = cp.bmat([[self.rate * P, A @ G], [G.T @ A.T, self.rate * (G + G.T - P)]])
                cons.append(0.5 * (M + M.T) >> (d + self.t) * I2)
        else:
            raise _method_error(method)
        self.problem = cp.Problem(cp.Maximize(self.t), cons)

    def set(self, mset: MatrixSet, rate: float) -> None:
        self.rate.value = float(rate)
        for par, A in zip(self.A, mset.matrices):
            par.value = np.array(A)
        for par, d in zip(self.delta, mset.node_delta):
            par.value = float(d)

    def run(self, mset: MatrixSet, rate: float) -> SolveRecord:
        self.set(mset, rate)
        return solve(self.problem)


def _outer_columns(X: np.ndarray) -> np.ndarray:
    """``[vec(x_1 x_1ᵀ), ..., vec(x_k x_kᵀ)]`` for the columns x_j of X, (rows², k)."""
    X = np.asarray(X, dtype=float)
    return np.einsum("ia,ja->ija", X, X).reshape(X.shape[0] ** 2, X.shape[1])


class _CompiledStructured:
    """The structured-remainder LMIs for N nodes (DPP: matrices, maps and bounds are parameters).

    ``Ū diag(ℓ) Ūᵀ = Σ_a ℓ_a u_a u_aᵀ = mat(O ℓ)`` with the parameter ``O = [vec(u_a u_aᵀ)]_a`` and the side
    condition ``D diag(λ) Dᵀ = mat(Q_i λ)``, ``Q_i = [vec(d_b d_bᵀ)]_b`` (QS transposed), so every product is
    one parameter times one variable and each node costs a handful of cvxpy atoms: this halves the first
    canonicalisation and makes a re-solve's parameter substitution ~20x cheaper than one parameter per
    outer product (measured, ``benchmarks/certify.py``), with the same conic problem.
    """

    def __init__(self, method: str, N: int, n: int, nu: int, nv: int):
        if method not in METHODS:
            raise _method_error(method)
        self.method = method
        self.structured = True
        self.rate = cp.Parameter(nonneg=True, name="rate")
        self.A = [cp.Parameter((n, n), name=f"A{i}") for i in range(N)]
        # PDLF: Q_i = [vec(d_b d_bᵀ)]_b over the columns d_b of D_i; QS: over the rows e_a of D_i
        ks, kq = (nu, nv) if method == "pdlf" else (nv, nu)
        self.Q = [cp.Parameter((ks * ks, kq), name=f"Q{i}") for i in range(N)]
        self.t = cp.Variable(name="t")
        self.ell = cp.Variable((N, nu), nonneg=True, name="ell")
        self.lam = cp.Variable((N, nv), nonneg=True, name="lam")
        cons = [self.t <= 1.0]
        if method == "pdlf":
            self.O = cp.Parameter((n * n, nu), name="Ou")  # [vec(u_a u_aᵀ)]_a
            self.V = cp.Parameter((nv, n), name="V")
            self.P = [cp.Variable((n, n), symmetric=True, name=f"P{i}") for i in range(N)]
            self.G = G = cp.Variable((n, n), name="G")
            In = np.eye(n)
            Gn = cp.bmat([[In, G], [G.T, In]])
            cons.append(0.5 * (Gn + Gn.T) >> 0)
            VG = self.V @ G
            Ibig = np.eye(2 * n + nv)
            Znv = np.zeros((n, nv))
            for i in range(N):
                A, P = self.A[i], self.P[i]
                UU = cp.reshape(self.O @ self.ell[i], (n, n), order="F")
                AG = A @ G
                big = cp.bmat([
                    [self.rate * P - UU, AG, Znv],
                    [AG.T, self.rate * (G + G.T - P), VG.T],
                    [Znv.T, VG, cp.diag(self.lam[i])],
                ])
                cons.append(big >> self.t * Ibig)  # symmetric by construction (cvxpy uses the symmetric part)
                side = cp.diag(self.ell[i]) - cp.reshape(self.Q[i] @ self.lam[i], (nu, nu), order="F")
                cons.append(side >> 0)
        else:
            self.O = cp.Parameter((n * n, nv), name="Ov")  # [vec(v_bᵀ v_b)]_b
            self.U = cp.Parameter((n, nu), name="U")
            self.P = [cp.Variable((n, n), symmetric=True, name="P")]
            self.G = None
            P = self.P[0]
            cons.append(P << np.eye(n))
            PU = P @ self.U
            Ibig = np.eye(2 * n + nu)
            Znu = np.zeros((n, nu))
            for i in range(N):
                A = self.A[i]
                VV = cp.reshape(self.O @ self.lam[i], (n, n), order="F")
                PA = P @ A
                big = cp.bmat([
                    [self.rate * P - VV, PA.T, Znu],
                    [PA, self.rate * P, PU],
                    [Znu.T, PU.T, cp.diag(self.ell[i])],
                ])
                cons.append(big >> self.t * Ibig)  # symmetric by construction
                side = cp.diag(self.lam[i]) - cp.reshape(self.Q[i] @ self.ell[i], (nv, nv), order="F")
                cons.append(side >> 0)
        self.problem = cp.Problem(cp.Maximize(self.t), cons)

    def set(self, mset: MatrixSet, rate: float) -> None:
        self.rate.value = float(rate)
        for par, A in zip(self.A, mset.matrices):
            par.value = np.array(A)
        for par, D in zip(self.Q, mset.node_entries):
            par.value = _outer_columns(D if self.method == "pdlf" else D.T)
        U, V = np.asarray(mset.U), np.asarray(mset.V)
        if self.method == "pdlf":
            self.O.value = _outer_columns(U)
            self.V.value = V
        else:
            self.O.value = _outer_columns(V.T)
            self.U.value = U

    def run(self, mset: MatrixSet, rate: float) -> SolveRecord:
        self.set(mset, rate)
        return solve(self.problem)


_CACHE: dict = {}


def _compiled(method: str, mset: MatrixSet):
    """The compiled problem for the shape of ``mset`` (one per process; forked workers inherit it)."""
    if mset.structured:
        key = ("structured", method, mset.size, mset.n, mset.U.shape[1], mset.V.shape[0])
    else:
        key = (method, mset.size, mset.n)
    if key not in _CACHE:
        if len(_CACHE) > 16:
            _CACHE.clear()
        _CACHE[key] = (_CompiledStructured(method, *key[2:]) if mset.structured
                       else _Compiled(method, mset.size, mset.n))
    return _CACHE[key]


SCALINGS = ("none", "unit")


def _scaled_maps(mset: MatrixSet):
    """Powers of two ``a``, ``b`` normalising the columns of U and the rows of Vr, and the set with
    ``U diag(a)``, ``diag(b) Vr``, ``D / (a bᵀ)``: the same remainder set ``{U Θ Vr : |Θ| <= D}``, so an
    equivalent LMI whose multipliers are ``ℓ = a² ℓ'``, ``λ = λ' / b²`` (PDLF; QS: ``ℓ = ℓ' / a²``,
    ``λ = b² λ'``), each block a congruence of the other (module docstring, structured remainder)."""
    a = 2.0 ** -np.round(np.log2(np.maximum(np.linalg.norm(mset.U, axis=0), 1e-300)))
    b = 2.0 ** -np.round(np.log2(np.maximum(np.linalg.norm(mset.V, axis=1), 1e-300)))
    scaled = MatrixSet(mset.matrices, mset.cells, mset.delta, mset.description,
                       entries=np.asarray(mset.entries) / a[None, :, None] / b[None, None, :],
                       U=np.asarray(mset.U) * a[None], V=np.asarray(mset.V) * b[:, None])
    return a, b, scaled


def precompile(mset: MatrixSet, *, method: str = "pdlf") -> bool:
    """Canonicalise (cvxpy) the LMI problem of the shape of ``mset`` now, without solving it.

    Processes forked afterwards inherit the compiled problem (:func:`studio.lmi.certify.certify_controllers`
    compiles each shape once in the parent instead of once per worker). Returns True if it compiled.
    """
    mset = _as_set(mset)
    if method not in METHODS:
        raise _method_error(method)
    comp = _compiled(method, mset)
    if getattr(getattr(comp.problem, "_cache", None), "param_prog", None) is not None:
        return False  # already compiled (cvxpy keeps the parametrised program of a DPP problem)
    comp.set(mset, 1.0)
    comp.problem.get_problem_data(cp.CLARABEL)
    return True


def _as_set(mset) -> MatrixSet:
    return mset if isinstance(mset, MatrixSet) else MatrixSet(matrices=np.asarray(mset, dtype=float))


def repair_side(method: str, mset: MatrixSet, ell: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raise the multipliers on the 'free' side just enough that the side condition holds exactly.

    The solver meets ``diag(ℓ) ⪰ D diag(λ) Dᵀ`` (PDLF) only to its tolerance; adding ``s ≥ -λ_min`` to ℓ
    makes it hold in floating point and costs the main LMI at most ``s ‖Ū‖²`` (checked afterwards).
    """
    D = mset.node_entries
    ell, lam = np.maximum(ell, 0.0), np.maximum(lam, 0.0)
    todo = np.arange(mset.size)
    for _ in range(3):
        if method == "pdlf":
            side = ell[todo, :, None] * np.eye(ell.shape[1])[None] - np.einsum("nab,nb,ncb->nac", D[todo],
                                                                                 lam[todo], D[todo])
        else:
            side = lam[todo, :, None] * np.eye(lam.shape[1])[None] - np.einsum("nab,na,nac->nbc", D[todo],
                                                                                 ell[todo], D[todo])
        lo = _lowest(0.5 * (side + side.transpose(0, 2, 1)))
        floor = 1e-12 * np.maximum(1.0, np.abs(side).max(axis=(1, 2), initial=0.0))  # above rounding: checkers agree
        bad = lo < floor
        if not bad.any():
            break
        bump = (floor - lo * (1 + 1e-6) + floor)[bad]
        idx = todo[bad]
        if method == "pdlf":
            ell[idx] = ell[idx] + bump[:, None]
        else:
            lam[idx] = lam[idx] + bump[:, None]
        todo = idx
    return ell, lam


def lyapunov_lmi(mset: MatrixSet | Sequence[np.ndarray], rate: float, *, method: str = "pdlf",
                 margin: float = DEFAULT_MARGIN, scaling: str = "none") -> LMIResult:
    """Test the QS or PDLF LMI of the module docstring at one rate ρ.

    Parameters
    ----------
    mset : MatrixSet or sequence of (n, n) arrays
        With a structured remainder (``entries``, ``U``, ``V``) the multiplier LMIs are used.
    rate : float
        ρ > 0.
    method : ``'qs'`` or ``'pdlf'``
    margin : float
        Required solver margin ``t``.
    scaling : ``'none'`` or ``'unit'``
        How the solver sees a structured remainder: with the maps ``U``, ``Vr`` of ``mset`` as they are, or
        with the columns of U and the rows of Vr scaled to unit norm by powers of two (:func:`_scaled_maps`:
        an equivalent LMI, the multipliers are mapped back exactly). The two are one problem in different
        units; Clarabel's accuracy is not: with 'none' the column multipliers of the quarter-car covers
        reach 1e4 next to O(1) entries and the margin stalls at ~1e-7 near the boundary, 'unit' keeps them
        O(1) (larger proven γ), while 'none' gives the solutions that descend furthest in ρ. The NumPy
        re-check is always on ``mset`` itself.

    Returns
    -------
    LMIResult
        ``feasible`` only if the status is ``'optimal'``, ``t >= margin`` and the NumPy re-check passes.
    """
    mset = _as_set(mset)
    if method not in METHODS:
        raise _method_error(method)
    if not (isinstance(rate, (int, float, np.floating, np.integer)) and np.isfinite(rate) and rate > 0):
        raise ProblemError(
            f"lyapunov_lmi: the rate must be a finite number > 0 (every eigenvalue is proven to have modulus "
            f"< rate), got {rate!r}; use e.g. rate = 1.0 for plain stability"
        )
    if scaling not in SCALINGS:
        raise ProblemError(f"unknown multiplier scaling {scaling!r}; expected one of {SCALINGS}")
    comp = _compiled(method, mset)
    a = b = None
    if mset.structured and scaling == "unit":
        a, b, solved_set = _scaled_maps(mset)
    else:
        solved_set = mset
    rec = comp.run(solved_set, rate)
    if not rec.accepted or comp.t.value is None:
        return LMIResult(method, float(rate), False, rec, reason=f"solver status {rec.status!r} is not a proof")
    t = float(comp.t.value)
    P = tuple(readonly(0.5 * (p.value + p.value.T)) for p in comp.P)
    G = None if comp.G is None else readonly(comp.G.value)
    ell = lam = None
    if comp.structured:
        ell, lam = np.array(comp.ell.value), np.array(comp.lam.value)
        if a is not None:  # back to the multipliers of the maps U, Vr of mset (exact: powers of two)
            if method == "pdlf":
                ell, lam = ell * (a**2)[None], lam / (b**2)[None]
            else:
                ell, lam = ell / (a**2)[None], lam * (b**2)[None]
        ell, lam = repair_side(method, mset, ell, lam)
        ell, lam = readonly(ell), readonly(lam)
    slack = readonly(recheck(method, mset, rate, P, G, ell, lam))
    if t < margin:
        return LMIResult(method, float(rate), False, rec, t, P, G, slack, reason=f"margin t = {t:.3g} < {margin:g}",
                         ell=ell, lam=lam)
    if slack.min() < CHECK_TOL:
        i = int(np.argmin(slack))
        return LMIResult(
            method, float(rate), False, rec, t, P, G, slack,
            reason=f"NumPy re-check failed at node {i}: slack = {slack[i]:.3g} < {CHECK_TOL:g}", ell=ell, lam=lam,
        )
    return LMIResult(method, float(rate), True, rec, t, P, G, slack, ell=ell, lam=lam)


def best_rate(
    mset: MatrixSet | Sequence[np.ndarray],
    *,
    method: str = "pdlf",
    tol: float = 1e-5,
    rate_max: float = 2.0,
    margin: float = DEFAULT_MARGIN,
) -> RateResult:
    """Smallest certified rate ρ* by bisection (generalised eigenvalue problem, docs/methods.md §2.1).

    The bisection starts from the necessary bound ``max_i ρ(A_i)`` and stops when the bracket is below
    ``tol``; the returned rate is the smallest one *proven* (status optimal and NumPy re-check).
    """
    mset = _as_set(mset)
    lo = float(mset.spectral_radii().max())
    recs: list[SolveRecord] = []

    def test(r):
        res = lyapunov_lmi(mset, r, method=method, margin=margin)
        recs.append(res.record)
        return res

    best = test(rate_max)
    if not best.feasible:
        return _rate_result(method, None, max(lo, rate_max), None, recs)
    hi = rate_max
    lo = min(lo, hi)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        res = test(mid)
        if res.feasible:
            hi, best = mid, res
        else:
            lo = mid
    return _rate_result(method, hi, lo, best, recs)


def _rate_result(method, rate, lower, res, recs) -> RateResult:
    return RateResult(
        method=method,
        rate=rate,
        lower=float(lower),
        result=res,
        n_solves=len(recs),
        compile_time=float(sum(r.compile_time for r in recs)),
        solve_time=float(sum(r.solve_time for r in recs)),
        total_time=float(sum(r.total_time for r in recs)),
        statuses=tuple(sorted({r.status for r in recs})),
    )


def parameter_margin(
    set_of_gamma: Callable[[float], MatrixSet],
    *,
    rate: float = 1.0,
    method: str = "pdlf",
    gamma_max: float = 4.0,
    tol: float = 1e-2,
    gamma_min: float = 1e-3,
    margin: float = DEFAULT_MARGIN,
) -> MarginResult:
    """Parameter margin γ*: the largest scaling γ of the set about its nominal point that stays certified.

    Parameters
    ----------
    set_of_gamma : callable
        ``γ -> MatrixSet`` for the box scaled by γ about the nominal point (γ = 1: the given box).
        It may raise :class:`~studio.errors.InfeasibleError` for a γ whose set cannot be built (e.g. a
        mass range reaching zero); that γ counts as not certified.
    rate : float
        The rate to certify (1 = plain stability).
    gamma_max : float
        Upper end of the search; ``capped`` is set if γ = gamma_max is certified.
    tol : float
        Relative bracket width at which the bisection stops.
    gamma_min : float
        Smallest γ tried when looking for a first certified γ (halving from min(1, gamma_max/2)).
    """
    import time

    t0 = time.perf_counter()
    n_solves = 0

    def test(g):
        nonlocal n_solves
        try:
            ms = set_of_gamma(g)
        except InfeasibleError:
            return None, None
        n_solves += 1
        return lyapunov_lmi(ms, rate, method=method, margin=margin), ms

    res, ms = test(gamma_max)
    if res is not None and res.feasible:
        return MarginResult(gamma_max, None, rate, method, True, res, ms, n_solves, time.perf_counter() - t0)
    lo, hi = 0.0, gamma_max
    best = best_set = None
    g = min(1.0, gamma_max / 2)
    # find a certified γ first (γ = 1, then halving), then bisect
    while g >= gamma_min:
        res, ms = test(g)
        if res is not None and res.feasible:
            lo, best, best_set = g, res, ms
            break
        hi = g
        g /= 2
    if best is None:
        return MarginResult(None, hi, rate, method, False, None, None, n_solves, time.perf_counter() - t0)
    while hi - lo > tol * max(lo, 1e-12):
        mid = 0.5 * (lo + hi)
        res, ms = test(mid)
        if res is not None and res.feasible:
            lo, best, best_set = mid, res, ms
        else:
            hi = mid
    return MarginResult(lo, hi, rate, method, False, best, best_set, n_solves, time.perf_counter() - t0)
