"""Stage *structure*: invariant zeros and the Edwards–Spurgeon output-feedback canonical form.

The canonical form (docs/methods.md §1.1; docs/paper.md (7)-(8)) is reached by one similarity ``x_can = T_can x``
with blocks ``(x0, x1, y1, y2)`` of sizes ``(r, n-p-r, p-m, m)``::

    A = [[A11 A12 A13 A14],      B = [0; 0; 0; B2],      C = [0  T],  T orthogonal (p x p)
         [ 0  A22 A23 A24],
         [ 0  A32 A33 A34],
         [A41 A42 A43 A44]]

``λ(A11)`` are the invariant zeros of ``(A, B, C)`` (they are fixed modes of every sliding motion).
Rank decisions (rank C, rank CB, the observability staircase that finds r) use one stated tolerance,
recorded in the result.

Zeros of non-square systems (:func:`invariant_zeros`, :func:`near_zeros`) are computed here by squaring
the system down with seeded orthonormal projections (``K C`` for p > m, ``B K`` for p < m) and keeping the
zeros of the square system at which the non-square Rosenbrock matrix itself loses rank (or nearly so).
A projection keeps every zero of the original system (the null vector of the Rosenbrock matrix survives
the projection: the column one for p > m, the row one for p < m) and adds spurious ones that move with the
projection and at which the original matrix keeps its rank. SLICOT AB08ND (slycot) is not used for this:
on the reduced triple of the full car (6 states, 4 inputs, 3 outputs) it reports no zero where the
Rosenbrock matrix has a singular value of 1e-14 (two exact zeros near ``exp(-Ts c/d)``); it remains the
tests' second way on random systems.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import StructureError, check_shape

__all__ = [
    "CanonicalForm",
    "canonical_form",
    "invariant_zeros",
    "rosenbrock_singular_values",
    "NearZeros",
    "near_zeros",
    "NEAR_ZERO_RTOL",
    "observability_staircase",
    "default_tol",
]

#: Depth of a dip of the balanced Rosenbrock matrix, relative to its level on the unit circle, below which
#: a point counts as a near-zero (:func:`near_zeros`). Measured on the vehicles at Ts = 5 ms: exact zeros
#: sit at 1e-14..1e-12, the sampled images of continuous zeros (``exp(-Ts c/d)``) at 2e-4..5e-4, spurious
#: zeros of a squared-down system at 5e-2 and above; 5e-3 is a decade from either side.
NEAR_ZERO_RTOL = 5e-3


def default_tol(*mats: ArrayLike | None) -> float:
    """Default absolute tolerance of rank decisions: ``1e-9 · max(1, max ‖M‖₂)``.

    Chosen so that exact structural zeros (e.g. z = 1 of velocity/acceleration outputs, seen at ~1e-14)
    count, while near-zeros such as ``exp(-Ts c_c/d_c)`` of the quarter car (seen at ~1e-5) do not.
    """
    scale = max([1.0] + [float(np.linalg.norm(M, 2)) for M in mats if np.size(M)])
    return 1e-9 * scale


def _check_abc(A, B, C):
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    n = A.shape[0] if A.ndim == 2 else -1
    check_shape("A", A, (n, n))
    check_shape("B", B, (n, None))
    check_shape("C", C, (None, n))
    return A, B, C


def rosenbrock_singular_values(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None = None,
                               z: complex = 0.0) -> np.ndarray:
    """Singular values of the Rosenbrock matrix ``[[A - zI, B], [C, D]]`` at a point z."""
    A, B, C = _check_abc(A, B, C)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float)
    R = np.block([[A - z * np.eye(n), B], [C, D]]).astype(complex)
    return np.linalg.svd(R, compute_uv=False)


def _square_zeros(A, B, C, D) -> np.ndarray:
    """Finite generalized eigenvalues of the Rosenbrock pencil of a square system (p = m)."""
    n, m = B.shape
    LHS = np.block([[A, B], [C, D]])
    RHS = np.zeros((n + m, n + m))
    RHS[:n, :n] = np.eye(n)
    w = sla.eig(LHS, RHS, right=False, homogeneous_eigvals=True)
    alpha, beta = w[0], w[1]
    finite = np.abs(beta) > 1e-12 * np.maximum(1.0, np.abs(alpha))
    return alpha[finite] / beta[finite]


def _squared_down(A, B, C, D, seed) -> list[np.ndarray]:
    """Zeros of the system (p = m) or of two seeded orthonormal square-downs of it (p ≠ m)."""
    m, p = B.shape[1], C.shape[0]
    if p == m:
        return [_square_zeros(A, B, C, D)]
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2):
        if p > m:
            K = np.linalg.qr(rng.standard_normal((p, m)))[0].T  # (m, p), orthonormal rows
            out.append(_square_zeros(A, B, K @ C, K @ D))
        else:
            K = np.linalg.qr(rng.standard_normal((m, p)))[0]  # (m, p), orthonormal columns
            out.append(_square_zeros(A, B @ K, C, D @ K))
    return out


def _smallest_rosenbrock(A, B, C, D, z) -> float:
    n = A.shape[0]
    R = np.block([[A - z * np.eye(n), B], [C, D]])
    return float(np.linalg.svd(R, compute_uv=False)[-1])


def invariant_zeros(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None = None, *,
                    tol: float | None = None) -> np.ndarray:
    """Invariant zeros of ``(A, B, C, D)``, square or not (finite values only), sorted by modulus.

    Square systems: finite generalized eigenvalues of the Rosenbrock pencil
    ``[[A, B], [C, D]] - z [[I, 0], [0, 0]]``. Non-square systems (p ≠ m): the zeros of two seeded orthonormal
    square-downs (module docstring) at which the Rosenbrock matrix of the system itself loses rank (smallest
    singular value below ``tol``, default ``10 ·`` :func:`default_tol` of ``[A B; C D]``, which keeps exact
    zeros, seen at ~1e-14, and leaves out the near-zeros of :func:`near_zeros`, seen at ~1e-5); of the two
    projections the one with fewer such zeros is kept (a spurious zero lying by chance on a true one counts
    only once).
    """
    A, B, C = _check_abc(A, B, C)
    m, p = B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float)
    check_shape("D", D, (p, m))
    if p == m:
        z = _square_zeros(A, B, C, D)
    else:
        tol_ = default_tol(np.block([[A, B], [C, D]])) * 10 if tol is None else tol
        kept = [np.array([zz for zz in zs if _smallest_rosenbrock(A, B, C, D, zz) < tol_], dtype=complex)
                for zs in _squared_down(A, B, C, D, 0)]
        z = min(kept, key=len)
    z = np.asarray(z, dtype=complex)
    return z[np.argsort(np.abs(z), kind="stable")]


@dataclass(frozen=True)
class NearZeros:
    """Exact and near invariant zeros of a system (:func:`near_zeros`).

    Attributes
    ----------
    values : complex array
        The zeros, sorted by modulus (a cluster of k zeros is listed k times).
    distance : float array
        Smallest singular value of the balanced Rosenbrock matrix at each value: the 2-norm distance, relative
        to the balanced system, to the nearest system that has the value as an exact zero.
    level : float
        Median of the same singular value on the unit circle (the depth a dip is measured against).
    exact : bool array
        ``distance`` at rounding level (below ``1e-9 · level``).
    rtol : float
        The relative depth used.
    """

    values: np.ndarray
    distance: np.ndarray
    level: float
    exact: np.ndarray
    rtol: float

    @property
    def size(self) -> int:
        return int(self.values.size)


def near_zeros(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None = None, *, rtol: float = NEAR_ZERO_RTOL,
               seed: int = 0) -> NearZeros:
    """Points where the Rosenbrock matrix of ``(A, B, C, D)`` loses rank or nearly so (docs/methods.md §1.2, §4.3).

    A sampled plant whose continuous model has zeros but more outputs than inputs (or fewer) keeps only the
    zeros that are structural (e.g. ``z = 1`` of velocity outputs); the others, such as ``s = -c/d`` of a
    suspension, become near-zeros close to ``exp(-Ts c/d)``: points where no exact zero is, but where the
    smallest singular value of ``[[A - zI, B̂], [Ĉ, D̂]]`` dips far below its level elsewhere. Any static
    output feedback moves the closed-loop eigenvalues that sit there only with a gain that grows as the dip
    deepens; :func:`studio.smc.design_surface` sets them aside as near-fixed sliding modes.

    Balanced matrix: ``B̂ = B/‖B‖``, ``Ĉ = C/‖C‖``, ``D̂ = D/(‖B‖‖C‖)`` (input and output scalings leave the
    zeros unchanged). Candidates: the zeros of the square-downs of :func:`invariant_zeros`; a candidate is
    kept where the smallest singular value is below ``rtol`` times its median on the unit circle
    (:data:`NEAR_ZERO_RTOL`); of the two projections the one with fewer kept candidates wins.

    Parameters
    ----------
    A (n, n), B (n, m), C (p, n), D (p, m) : arrays (discrete or continuous time alike)
    rtol : float
        Relative depth of a near-zero.
    seed : int
        Seed of the projections (deterministic).

    Returns
    -------
    NearZeros
    """
    A, B, C = _check_abc(A, B, C)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float)
    check_shape("D", D, (p, m))
    if not (0.0 < rtol < 1.0):
        raise StructureError(f"near_zeros: rtol must lie in (0, 1), got {rtol}")
    empty = np.zeros(0)
    if n == 0 or m == 0 or p == 0:
        return NearZeros(readonly(empty, complex), readonly(empty), 0.0, readonly(empty, bool), rtol)
    b = max(float(np.linalg.norm(B, 2)), 1e-300)
    c = max(float(np.linalg.norm(C, 2)), 1e-300)
    Bh, Ch, Dh = B / b, C / c, D / (b * c)
    ring = np.exp(2j * np.pi * (np.arange(24) + 0.5) / 24)
    level = float(np.median([_smallest_rosenbrock(A, Bh, Ch, Dh, z) for z in ring]))
    best = None
    for zs in _squared_down(A, Bh, Ch, Dh, seed):
        zs = zs[np.abs(zs) < 1e6]
        d = np.array([_smallest_rosenbrock(A, Bh, Ch, Dh, z) for z in zs])
        keep = d <= rtol * level
        if best is None or np.sum(keep) < best[0].size:
            best = (zs[keep], d[keep])
    z, d = best
    o = np.argsort(np.abs(z), kind="stable")
    z, d = z[o], d[o]
    return NearZeros(values=readonly(z, complex), distance=readonly(d), level=level,
                     exact=readonly(d <= 1e-9 * level, bool), rtol=rtol)


def observability_staircase(A: np.ndarray, C: np.ndarray, *, tol: float) -> tuple[np.ndarray, int]:
    """Orthogonal ``T_o`` putting ``(A, C)`` in observability staircase form, unobservable part first.

    Returns ``(T_o, r)`` with ``T_o A T_oᵀ = [[Ao11, Ao12], [0, Ao22]]``, ``C T_oᵀ = [0, Co2]``,
    ``Ao11`` (r x r) unobservable and ``(Ao22, Co2)`` observable (docs/methods.md §1.1 step 4). Computed as the
    controllability staircase of the dual pair ``(Aᵀ, Cᵀ)`` by successive SVDs (rank decisions with
    ``tol``).
    """
    A = np.asarray(A, dtype=float)
    C = np.asarray(C, dtype=float)
    q = A.shape[0]
    if q == 0:
        return np.zeros((0, 0)), 0
    if C.shape[0] == 0:
        return np.eye(q), q
    At = A.T.copy()
    Z = np.eye(q)
    Bblk = C.T.copy()  # (q, l)
    k = 0  # coordinates found controllable (of the dual), stacked first
    while k < q:
        U, s, _ = np.linalg.svd(Bblk, full_matrices=True)
        rho = int(np.sum(s > tol))
        if rho == 0:
            break
        # rotate the remaining coordinates k: by U (U^T applied to rows, U to columns)
        Zk = np.eye(q)
        Zk[k:, k:] = U
        At = Zk.T @ At @ Zk
        Z = Z @ Zk
        new_k = k + rho
        Bblk = At[new_k:, k:new_k]
        k = new_k
    r = q - k
    # In coordinates x' = Z^T x: (A^T) block upper-triangular, controllable first. Transpose and reorder so
    # that the unobservable block of (A, C) comes first.
    perm = np.r_[np.arange(k, q), np.arange(0, k)]
    T_o = Z.T[perm, :]
    return T_o, r


@dataclass(frozen=True)
class CanonicalForm:
    """Edwards–Spurgeon output-feedback canonical form (docs/methods.md §1.1).

    Attributes
    ----------
    T_can : (n, n) array
        ``x_can = T_can x``.
    T_can_inv : (n, n) array
    A, B, C : arrays
        ``T_can A T_can⁻¹``, ``T_can B``, ``C T_can⁻¹ = [0 T]``.
    T : (p, p) orthogonal array
    B2 : (m, m) nonsingular array
    sizes : tuple (r, n1, q, m)
        Block sizes of ``(x0, x1, y1, y2)``; ``n1 = n - p - r``, ``q = p - m``.
    zeros : complex array
        ``λ(A11)``, the invariant zeros.
    tol : float
        Absolute tolerance used for every rank decision.
    """

    T_can: np.ndarray
    T_can_inv: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    T: np.ndarray
    B2: np.ndarray
    sizes: tuple
    zeros: np.ndarray
    tol: float

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def p(self) -> int:
        return self.C.shape[0]

    @property
    def r(self) -> int:
        return self.sizes[0]

    def slices(self) -> tuple[slice, slice, slice, slice]:
        """Index slices of the blocks x0, x1, y1, y2."""
        r, n1, q, m = self.sizes
        c = np.cumsum([0, r, n1, q, m])
        return tuple(slice(int(c[i]), int(c[i + 1])) for i in range(4))

    def block(self, i: int, j: int) -> np.ndarray:
        """Block ``A_ij`` (1-based, as in the paper: 1 = x0, 2 = x1, 3 = y1, 4 = y2)."""
        s = self.slices()
        return self.A[s[i - 1], s[j - 1]]

    def reduced_triple(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Ã, B̃, C̃)`` of the sliding-surface static-output-feedback problem (docs/methods.md §1.2).

        Sliding eigenvalues are ``λ(A11) ∪ λ(Ã - B̃ M C̃)``, ``Ã = [[A22, A23], [A32, A33]]``,
        ``B̃ = [A24; A34]``, ``C̃ = [0 I_{p-m}]``.
        """
        r, n1, q, m = self.sizes
        At = np.block([[self.block(2, 2), self.block(2, 3)], [self.block(3, 2), self.block(3, 3)]])
        Bt = np.vstack([self.block(2, 4), self.block(3, 4)])
        Ct = np.hstack([np.zeros((q, n1)), np.eye(q)])
        return At.reshape(n1 + q, n1 + q), Bt.reshape(n1 + q, m), Ct


def canonical_form(A: ArrayLike, B: ArrayLike, C: ArrayLike, *, tol: float | None = None) -> CanonicalForm:
    """Bring ``(A, B, C)`` to the Edwards–Spurgeon canonical form (docs/methods.md §1.1, steps 1-4).

    Parameters
    ----------
    A : (n, n), B : (n, m), C : (p, n) arrays (discrete time; the method needs p ≥ m, rank C = p,
        rank B = m and rank(CB) = m).
    tol : float, optional
        Absolute tolerance for rank decisions; default :func:`default_tol` of ``[A B; C 0]``.

    Raises
    ------
    StructureError
        If p < m, rank C < p, or rank(CB) < m (with what to do about it).
    """
    A, B, C = _check_abc(A, B, C)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    tol = default_tol(np.block([[A, B], [C, np.zeros((p, m))]])) if tol is None else float(tol)
    if p < m:
        raise StructureError(
            f"the plant has fewer outputs (p = {p}) than inputs (m = {m}); the sliding-mode method needs p >= m: "
            f"add sensors or control fewer actuators"
        )
    if p > n:
        raise StructureError(f"the plant has more outputs (p = {p}) than states (n = {n}); remove dependent outputs")
    Uc, sc, Vct = np.linalg.svd(C)
    rank_c = int(np.sum(sc > tol))
    if rank_c < p:
        raise StructureError(
            f"rank C = {rank_c} < p = {p} (singular values {np.array2string(sc, precision=3)}): the outputs are "
            f"linearly dependent; remove the redundant output(s)"
        )
    CB = C @ B
    s_cb = np.linalg.svd(CB, compute_uv=False)
    rank_cb = int(np.sum(s_cb > tol))
    if rank_cb < m:
        raise StructureError(
            f"rank(CB) = {rank_cb} < m = {m} (singular values of CB: {np.array2string(s_cb, precision=3)}, "
            f"tolerance {tol:.1e}): the method needs relative degree one from every input. Measure an output that "
            f"responds to each input within one sample (e.g. a velocity or acceleration instead of a displacement), "
            f"or shift the outputs"
        )
    # 1. output block
    Nc = Vct[p:, :].T  # (n, n-p) orthonormal basis of ker C
    Tc = np.vstack([Nc.T, C])
    # 2. QR of CB, reversed columns: T_b^T CB = [0; B2]
    Q, _ = np.linalg.qr(CB, mode="complete")
    Tb = Q[:, ::-1]
    T1 = sla.block_diag(np.eye(n - p), Tb.T) @ Tc
    B1 = T1 @ B
    B2 = B1[n - m :, :]
    # 3. clear the unmeasured rows of B
    Td = np.eye(n)
    Td[: n - p, n - m :] = -B1[: n - p, :] @ np.linalg.inv(B2)
    T2 = Td @ T1
    A2 = T2 @ A @ np.linalg.inv(T2)
    # 4. observability staircase of (A_111, A_121)
    q = p - m
    A111 = A2[: n - p, : n - p]
    A121 = A2[n - p : n - p + q, : n - p]
    To, r = observability_staircase(A111, A121, tol=tol)
    T_can = sla.block_diag(To, np.eye(p)) @ T2
    T_can_inv = np.linalg.inv(T_can)
    Acan = T_can @ A @ T_can_inv
    Bcan = T_can @ B
    Ccan = C @ T_can_inv
    T = Ccan[:, n - p :].copy()
    sizes = (r, n - p - r, q, m)
    s0 = slice(0, r)
    zeros = np.linalg.eigvals(Acan[s0, s0]) if r else np.zeros(0, complex)
    zeros = zeros[np.argsort(np.abs(zeros), kind="stable")]
    return CanonicalForm(
        T_can=readonly(T_can),
        T_can_inv=readonly(T_can_inv),
        A=readonly(Acan),
        B=readonly(Bcan),
        C=readonly(Ccan),
        T=readonly(T),
        B2=readonly(B2),
        sizes=sizes,
        zeros=readonly(zeros, complex),
        tol=tol,
    )
