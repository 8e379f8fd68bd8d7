"""Stage *identify* (docs/paper.md step 1): a discrete-time state-space model of rig + specimen from a noise run.

The rig is driven with broadband noise ``u`` (N, m) and the responses ``y`` (N, p) are recorded every ``ts``
seconds. :func:`identify` returns ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` with the order
read from the singular values of the subspace step, and a decision about ``D``: the method of the paper
needs ``y = C x`` (docs/paper.md (1), relative degree one), so a negligible ``D`` is set to zero and the model
refitted, and a significant one is kept and flagged (:attr:`IdentifiedModel.feedthrough`).

Algorithm (written here, not taken from a library)
--------------------------------------------------
PO-MOESP (past-outputs MOESP; Verhaegen 1994, Verhaegen & Verdult 2007 *Filtering and System
Identification*, §9.6), with every step a stable factorisation:

1. channels are scaled to unit RMS (velocity and acceleration differ by a factor ~30 on the quarter car,
   and an unscaled SVD would weigh the larger one only);
2. block Hankel matrices with ``s`` block rows of past/future inputs and outputs; LQ factorisation
   ``[U_f; U_p; Y_p; Y_f] = L Q`` (QR of the transpose, never a product with its own transpose);
3. SVD of ``L32`` (the part of ``Y_f`` explained by the instrument ``[U_p; Y_p]`` after ``U_f`` is removed);
   its left singular vectors span the extended observability matrix ``Gamma_s``; the order is the last
   index with ``sigma_k / sigma_{k+1} >= 3`` (gap rule, :func:`select_order`) unless given;
4. ``C`` = first block row of ``Gamma_s``; ``A`` from the shift invariance
   ``Gamma_s[:-p] A = Gamma_s[p:]`` by least squares;
5. ``B``, ``D`` and the initial state by linear least squares on the output error over the whole record,
   ``y[k] = C A^k x0 + sum_t C A^{k-1-t} B u[t] + D u[t]`` (the regressors are convolutions, computed
   by FFT); with ``D`` fixed to zero when the check in (6) says so;
6. ``D`` check: the contribution ``rms(D u_i) / rms(y_i)`` per output; below ``d_tol`` (default 1 %)
   ``D := 0`` and ``B``, ``x0`` are refitted.
7. optionally, known blocking zeros (``H(z) = 0``, e.g. z = 1 for velocity/acceleration outputs of a
   base-driven rig) are imposed exactly in step 5, which is linear in B and D: the sliding-surface design
   needs the structural zero at z = 1 exact, not at ``1 + O(noise)`` (see :func:`identify`).

This module is the algorithm only: arrays in, :class:`IdentifiedModel` / :class:`Validation` out. Files
live one layer up: records (CSV ``t, inputs..., outputs...``), ``model.npz``, the ``[plant]`` TOML
fragment and the ``studio identify`` folder in :mod:`studio.io.identification`, the validation figure in
:mod:`studio.figures`.

A second route, ``method="n4sid"`` (Van Overschee & De Moor 1994: oblique projection
``O = L32 L22^+ [U_p; Y_p]``, SVD, state sequence ``X = S^{1/2} V^T``, then ``[A B; C D]`` by one least
squares on consecutive states), shares only steps 1-3 (scaling, LQ, order) and is used to cross-check
the first one in the tests. On noisy records it is the less accurate of the two (quarter car, 2 % sensor
noise, s = 30: FRF error 1.8 % of the peak against 0.17 % for PO-MOESP, whose B and D minimise the
output error).

Why not a library: ``nfoursid`` 1.0.2 (PyPI, July 2025, the only maintained pure-Python subspace package
found) implements this family, and on noise-free MIMO data (n = 4..6, m = 1..2, p = 2..3, with and without
D) it returns the right transfer function (FRF error 5e-15 of the peak, as this module; with 5 % sensor
noise both are within 0.2-0.4 %), in 1.1-1.7 s against 0.01-0.1 s here for 3000 samples. It does not do
what this stage needs: it always estimates ``D`` (no way to impose ``y = C x``), has no order
selection (a plot to read by eye), forms ``pinv(X X^T)`` (squaring the condition number of the state
regression), takes a pandas DataFrame (a dependency this package does not otherwise need), and raises
bare ``Exception`` / ``ValueError``. The algorithm is short enough to own and test here.

Validation (:func:`validate`) simulates the model in free run on a separate record (initial state fitted
by least squares, as the identification does) and reports the paper's VAF per output,
``(1 - var(y - yhat) / var(y)) * 100``, next to the H1 FRF of the record (:mod:`studio.frf`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from studio.discretize import DiscretePlant, readonly
from studio.errors import DimensionError, IdentificationError, StructureError, TargetError, check_shape
from studio.frf import FRF, as_record, estimate_frf, frf_of_model
from studio.lti import lsim
from studio.metrics import vaf

__all__ = [
    "IdentifiedModel",
    "Validation",
    "identify",
    "validate",
    "fit_initial_state",
    "select_order",
    "to_discrete_plant",
    "IdentificationError",
]

METHODS = ("moesp", "n4sid")
FEEDTHROUGH = ("auto", "estimate", "zero")




@dataclass(frozen=True)
class IdentifiedModel:
    """A discrete-time model identified from a record.

    Attributes
    ----------
    A, B, C, D : ndarray, shapes (n, n), (n, m), (p, n), (p, m)
        ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` in the units of the record.
    ts : float
        Sampling time in seconds.
    order : int
        State dimension n.
    order_selected : str
        ``"gap"`` (largest ratio of consecutive singular values) or ``"given"``.
    singular_values : ndarray, shape (s p,)
        Singular values of the subspace step (scaled data), for the order decision.
    method : str
        ``"moesp"`` or ``"n4sid"``.
    horizon : int
        Number of block rows s.
    feedthrough : str
        ``"zero"`` (D negligible and set to zero, or imposed), ``"estimated"`` (kept: y depends directly
        on u, which the sliding-mode method of the paper does not allow).
    d_ratio : ndarray, shape (p,)
        ``rms(D u_i) / rms(y_i)`` of the unconstrained estimate on the identification record.
    fit_vaf : ndarray, shape (p,)
        Free-run VAF (percent) on the identification record.
    x0 : ndarray, shape (n,)
        Initial state fitted on the identification record.
    input_names, output_names : tuple of str
    blocking_zeros : tuple of complex
        Points where ``H(z) = 0`` was imposed (see :func:`identify`).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    ts: float
    order: int
    order_selected: str
    singular_values: np.ndarray
    method: str
    horizon: int
    feedthrough: str
    d_ratio: np.ndarray
    fit_vaf: np.ndarray
    x0: np.ndarray
    input_names: tuple = ()
    output_names: tuple = ()
    blocking_zeros: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "blocking_zeros", tuple(complex(z) for z in self.blocking_zeros))
        for name in ("A", "B", "C", "D", "singular_values", "d_ratio", "fit_vaf", "x0"):
            object.__setattr__(self, name, readonly(getattr(self, name)))
        n = self.A.shape[0]
        check_shape("A", self.A, (n, n))
        check_shape("B", self.B, (n, None))
        check_shape("C", self.C, (None, n))
        check_shape("D", self.D, (self.C.shape[0], self.B.shape[1]))
        object.__setattr__(self, "ts", float(self.ts))
        object.__setattr__(self, "input_names", tuple(self.input_names) or tuple(f"u{i}" for i in range(self.m)))
        object.__setattr__(self, "output_names", tuple(self.output_names) or tuple(f"y{i}" for i in range(self.p)))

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
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A)))) if self.n else 0.0

    def frf(self, freqs: ArrayLike) -> np.ndarray:
        """Model FRF ``(F, p, m)`` at ``freqs`` (Hz)."""
        return frf_of_model(self.A, self.B, self.C, self.D, ts=self.ts, freqs=freqs)

    def summary(self) -> dict:
        """JSON-serialisable description (order decision, D decision, fit)."""
        sv = self.singular_values
        return {
            "method": self.method,
            "order": self.order,
            "order_selected": self.order_selected,
            "horizon": self.horizon,
            "singular_values": [float(v) for v in sv[: min(len(sv), 3 * self.order + 4)]],
            "feedthrough": self.feedthrough,
            "d_ratio": [float(v) for v in self.d_ratio],
            "fit_vaf": [float(v) for v in self.fit_vaf],
            "spectral_radius": self.spectral_radius,
            "ts": self.ts,
            "inputs": list(self.input_names),
            "outputs": list(self.output_names),
            "blocking_zeros": [[z.real, z.imag] for z in self.blocking_zeros],
        }


@dataclass(frozen=True)
class Validation:
    """Free-run validation of a model on a record.

    Attributes
    ----------
    vaf : ndarray, shape (p,)
        Paper's VAF per output, percent.
    yhat : ndarray, shape (N, p)
        Free-run model output (initial state fitted, see ``x0``).
    y : ndarray, shape (N, p)
        Measured output.
    x0 : ndarray, shape (n,)
    frf : FRF
        H1 estimate from the record.
    H_model : ndarray, shape (F, p, m)
        Model FRF on ``frf.freqs``.
    freqs_fine : ndarray, shape (K,)
        Log-spaced grid (Hz) from the first nonzero FRF bin to Nyquist, for figures.
    H_fine : ndarray, shape (K, p, m)
        Model FRF on ``freqs_fine``.
    """

    vaf: np.ndarray
    yhat: np.ndarray
    y: np.ndarray
    x0: np.ndarray
    frf: FRF
    H_model: np.ndarray
    freqs_fine: np.ndarray
    H_fine: np.ndarray
    ts: float
    input_names: tuple = ()
    output_names: tuple = ()

    def __post_init__(self):
        for name in ("vaf", "yhat", "y", "x0", "H_model", "freqs_fine", "H_fine"):
            object.__setattr__(self, name, readonly(getattr(self, name), complex if name.startswith("H_") else float))


# ----------------------------------------------------------------------------------------------- helpers


def _check_pair(u, y):
    u = as_record("u", u)
    y = as_record("y", y)
    if u.shape[0] != y.shape[0]:
        raise DimensionError(
            f"u has {u.shape[0]} samples but y has {y.shape[0]}; expected records of equal length "
            f"sampled together; trim both to the same time span"
        )
    if u.shape[1] == 0 or y.shape[1] == 0:
        raise DimensionError(f"u has {u.shape[1]} channels and y has {y.shape[1]}; expected at least one of each")
    return u, y


def _check_excitation(x, names, what, why):
    """Every channel must vary: a constant (or all-zero) channel identifies nothing (docs/methods.md §6 step 1)."""
    spread = np.std(x, axis=0)
    level = np.maximum(np.abs(np.mean(x, axis=0)), np.max(np.abs(x), axis=0))
    for j, nm in enumerate(names):
        if not spread[j] > 1e-12 * max(level[j], 1e-300):
            raise TargetError(f"{what} {nm!r} is constant over the record (std {spread[j]:.3g}); {why}")
    if what == "input" and x.shape[1] > 1:
        sv = np.linalg.svd((x - x.mean(axis=0)) / spread, compute_uv=False)
        if sv[-1] < 1e-8 * sv[0]:
            raise IdentificationError(f"the inputs {list(names)} are linearly dependent over the record; drive them "
                                      f"with independent noise")


def _check_ts(ts):
    try:
        ts = float(ts)
    except (TypeError, ValueError):
        raise TargetError(f"ts must be a number of seconds, got {ts!r}") from None
    if not np.isfinite(ts) or ts <= 0:
        raise TargetError(f"ts must be a positive sampling time in seconds, got {ts}")
    return ts


def check_model(A: ArrayLike, B: ArrayLike, C: ArrayLike,
                D: ArrayLike | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    n = A.shape[0] if A.ndim == 2 else -1
    check_shape("A", A, (n, n))
    B = np.asarray(B, dtype=float)
    check_shape("B", B, (n, None))
    C = np.asarray(C, dtype=float)
    check_shape("C", C, (None, n))
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else np.asarray(D, dtype=float)
    check_shape("D", D, (C.shape[0], B.shape[1]))
    return A, B, C, D


def _powers_CA(A, C, N):
    """``P[k] = C A^k`` for k < N, shape (N, p, n); stops early once the powers have decayed to rounding."""
    p, n = C.shape
    P = np.zeros((N, p, n))
    M = C.copy()
    ref = max(np.abs(C).max(), 1e-300)
    for k in range(N):
        P[k] = M
        M = M @ A
        if k % 64 == 63 and np.abs(M).max() < 1e-17 * ref:
            break
    return P


def _conv_regressors(P, u):
    """Output-error regressors of ``B`` (row-major vec): ``Phi[k, i, a, j] = sum_t P[k-1-t, i, a] u[t, j]``.

    Shape (N, p, n, m). FFT convolution; exact up to rounding for a stable or marginally stable ``A``.
    """
    N, p, n = P.shape
    m = u.shape[1]
    L = 1 << int(math.ceil(math.log2(2 * N)))
    Pf = np.fft.rfft(P, n=L, axis=0)  # (F, p, n)
    Uf = np.fft.rfft(u, n=L, axis=0)  # (F, m)
    conv = np.fft.irfft(Pf[:, :, :, None] * Uf[:, None, None, :], n=L, axis=0)[:N]  # sum_t P[k-t] u[t]
    out = np.zeros((N, p, n, m))
    out[1:] = conv[: N - 1]
    return out


def fit_initial_state(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, u: np.ndarray,
                      y: np.ndarray) -> np.ndarray:
    """Least-squares initial state ``x0`` (n,) minimising ``||y - lsim(A, B, C, D, u, x0=x0)[0]||``
    (:func:`studio.lti.lsim`): the free response ``C A^k x0`` is linear in ``x0``."""
    A, B, C, D = check_model(A, B, C, D)
    u, y = _check_pair(u, y)
    y0, _ = lsim(A, B, C, D, u)
    P = _powers_CA(A, C, u.shape[0]) if A.shape[0] else np.zeros((u.shape[0], C.shape[0], 0))
    G = P.reshape(-1, A.shape[0])
    x0, *_ = np.linalg.lstsq(G, (y - y0).reshape(-1), rcond=None)
    return x0


def select_order(singular_values: ArrayLike, *, max_order: int | None = None, gap: float = 3.0) -> int:
    """Gap rule: the order is the last index k whose ratio ``sigma_k / sigma_{k+1}`` is at least ``gap``.

    Singular values below ``1e-12 sigma_1`` count as ``1e-12 sigma_1`` (rounding level), so noise-free
    data give the exact order and rounding-level values make no gap. Between noise-level singular
    values the ratios stay near 1; taking the *last* significant gap rather than the largest one keeps
    weakly excited modes above the noise floor: on problems/quarter_car_record.csv (docs/paper.md Table 1
    system, 2 % sensor noise) with 10 block rows the values are 335, 200, 61, 2.5, 0.165, 0.161, ...; the
    largest ratio is at k = 3 (25), the last one above 3 at k = 4, the true order (with 30 block rows:
    435, 230, 178, 30, 0.31, 0.31, ...).

    Parameters
    ----------
    singular_values : array_like, shape (K,), descending
    max_order : int, optional
        Largest order considered (default K - 1).
    gap : float
        Smallest ratio that counts as a gap (default 3).

    Returns
    -------
    int
        The order (at least 1).
    """
    sv = np.asarray(singular_values, dtype=float)
    if sv.ndim != 1 or sv.size < 2:
        raise IdentificationError(f"need at least two singular values to choose an order, got {sv.size}")
    if not (np.isfinite(gap) and gap > 1):
        raise IdentificationError(f"gap must be a ratio > 1, got {gap}")
    kmax = sv.size - 1 if max_order is None else int(min(max_order, sv.size - 1))
    s = np.maximum(sv, 1e-12 * sv[0])
    ratios = s[:kmax] / s[1 : kmax + 1]
    big = np.flatnonzero(ratios >= gap)
    if big.size == 0:
        return int(np.argmax(ratios)) + 1
    return int(big[-1]) + 1


def _block_hankel(x, rows, cols):
    """Block Hankel matrix with ``rows`` block rows: block i = x[i : i + cols].T, shape (rows c, cols)."""
    c = x.shape[1]
    H = np.empty((rows * c, cols))
    for i in range(rows):
        H[i * c : (i + 1) * c] = x[i : i + cols].T
    return H


def _lq(u, y, s):
    """LQ factor L of [U_f; U_p; Y_p; Y_f] (only L is needed) and the Hankel matrices of the instrument."""
    N = u.shape[0]
    m, p = u.shape[1], y.shape[1]
    cols = N - 2 * s + 1
    Uh = _block_hankel(u, 2 * s, cols)
    Yh = _block_hankel(y, 2 * s, cols)
    Up, Uf = Uh[: s * m], Uh[s * m :]
    Yp, Yf = Yh[: s * p], Yh[s * p :]
    Mt = np.vstack([Uf, Up, Yp, Yf]).T
    R = np.linalg.qr(Mt, mode="r")
    L = R.T
    return L, np.vstack([Up, Yp])


def _zero_constraints(A, C, m, zeros, with_D):
    """Rows K with ``K theta = 0`` <=> ``C (z I - A)^{-1} B + D = 0`` at every z in ``zeros`` (linear in B, D).

    theta = [vec_row(B) (n m), x0 (n), vec_row(D) (p m)]; complex z give real and imaginary rows.
    """
    p, n = C.shape
    rows = []
    for z in zeros:
        try:
            G = C @ np.linalg.solve(complex(z) * np.eye(n) - A, np.eye(n))  # (p, n)
        except np.linalg.LinAlgError:
            raise IdentificationError(
                f"blocking zero {z} is a pole of the identified model; it cannot be imposed"
            ) from None
        K = np.zeros((p * m, n * m + n + (p * m if with_D else 0)), dtype=complex)
        for i in range(p):
            for j in range(m):
                K[i * m + j, [a * m + j for a in range(n)]] = G[i]
                if with_D:
                    K[i * m + j, n * m + n + i * m + j] = 1.0
        rows.append(K.real)
        if abs(complex(z).imag) > 0:
            rows.append(K.imag)
    return np.vstack(rows)


def _fit_BD_x0(A, C, u, y, *, with_D, zeros=()):
    """Least squares of B (and D) and x0 on the output error given (A, C) (step 5), optionally subject to
    ``H(z) = 0`` at the given blocking zeros."""
    N, m = u.shape
    p, n = C.shape
    P = _powers_CA(A, C, N)
    Phi = _conv_regressors(P, u).reshape(N * p, n * m)
    cols = [Phi, P.reshape(N * p, n)]
    if with_D:
        cols.append(np.einsum("ij,kl->kijl", np.eye(p), u).reshape(N * p, p * m))
    G = np.hstack(cols)
    scale = np.linalg.norm(G, axis=0)
    scale[scale == 0] = 1.0
    if len(zeros):
        K = _zero_constraints(A, C, m, zeros, with_D) / scale[None, :]
        Nk = sla.null_space(K)  # theta_scaled = Nk xi
        xi, *_ = np.linalg.lstsq((G / scale) @ Nk, y.reshape(-1), rcond=None)
        theta = (Nk @ xi) / scale
    else:
        theta, *_ = np.linalg.lstsq(G / scale, y.reshape(-1), rcond=None)
        theta = theta / scale
    B = theta[: n * m].reshape(n, m)
    x0 = theta[n * m : n * m + n]
    D = theta[n * m + n :].reshape(p, m) if with_D else np.zeros((p, m))
    return B, D, x0


def _observability_svd(L, s, m, p):
    """Left singular vectors and singular values of L32 (step 3): the column space of Gamma_s."""
    L32 = L[2 * s * m + s * p :, s * m : 2 * s * m + s * p]
    Uo, sv, _ = np.linalg.svd(L32, full_matrices=False)
    return Uo, sv


def _ac_from_gamma(Gamma, p):
    C = Gamma[:p].copy()
    A, *_ = np.linalg.lstsq(Gamma[:-p], Gamma[p:], rcond=None)
    return A, C


def identify(
    u: ArrayLike,
    y: ArrayLike,
    *,
    ts: float,
    order: int | None = None,
    max_order: int | None = None,
    gap: float = 3.0,
    horizon: int | None = None,
    method: str = "moesp",
    feedthrough: str = "auto",
    d_tol: float = 0.01,
    remove_means: bool = False,
    blocking_zeros: Sequence[complex] = (),
    input_names: Sequence[str] = (),
    output_names: Sequence[str] = (),
) -> IdentifiedModel:
    """Subspace identification of a MIMO discrete-time model from one input/output record.

    Parameters
    ----------
    u : array_like, shape (N, m)
        Input record (broadband excitation; the inputs must be persistently exciting of order 2s).
    y : array_like, shape (N, p)
        Output record.
    ts : float
        Sampling time in seconds.
    order : int, optional
        State dimension; default from the singular values by the gap rule (:func:`select_order`).
    max_order : int, optional
        Largest order the gap rule may choose (default ``(s - 1) p``).
    gap : float, optional
        Threshold ratio of the gap rule (:func:`select_order`, default 3).
    horizon : int, optional
        Block rows s of the Hankel matrices. Default 30 (shortened if the record is too short), at least
        ``order + 1``. More block rows lower the variance for slow, lightly damped modes at a cost growing
        like s^2: on problems/quarter_car_record.csv (2 % sensor noise) the FRF error of the model, in % of
        the peak per output, is 7.3 / 4.3 at s = 10, 1.3 / 0.8 at s = 20, 0.17 / 0.19 at s = 30 and
        0.12 / 0.16 at s = 40.
    method : {"moesp", "n4sid"}
        PO-MOESP (default) or the N4SID state-sequence route (see the module docstring).
    feedthrough : {"auto", "estimate", "zero"}
        ``"auto"``: estimate D, and set it to zero (refitting B) if ``rms(D u_i) <= d_tol rms(y_i)`` for
        every output; ``"estimate"``: keep the estimate; ``"zero"``: impose ``D = 0``.
    d_tol : float
        Threshold of the ``"auto"`` decision (default 0.01: D contributes at most 1 % of the output RMS).
    remove_means : bool
        Subtract the record means first (sensor offsets). Off by default: the offset between the mean of
        ``y`` and the response to the mean of ``u`` then looks like one extra mode at z = 1 (measured:
        order n + 1 on noise-free data), so use it only for records with real offsets.
    blocking_zeros : sequence of complex, optional
        Points z where the whole transfer matrix is known to vanish, imposed exactly on B and D
        (``C (z I - A)^{-1} B + D = 0``, linear in B and D; PO-MOESP only). Physics often fixes one: a
        rig that measures velocities or accelerations cannot see a constant base displacement, so
        ``H(1) = 0`` (docs/paper.md: z = 1 is an exact invariant zero of the quarter car). Without it the
        estimate puts that zero at ``1 + O(noise)``, the two outputs no longer share it, and the sliding
        surface design sees a movable mode stuck near z = 1. Complex zeros need their conjugates.
    input_names, output_names : sequence of str, optional

    Returns
    -------
    IdentifiedModel

    Raises
    ------
    DimensionError, TargetError
        Bad shapes, NaN, non-positive ``ts``.
    IdentificationError
        Record too short for the horizon, order larger than the horizon allows, bad option.
    """
    u, y = _check_pair(u, y)
    ts = _check_ts(ts)
    N, m = u.shape
    p = y.shape[1]
    if method not in METHODS:
        raise IdentificationError(f"method must be one of {METHODS}, got {method!r}")
    if feedthrough not in FEEDTHROUGH:
        raise IdentificationError(f"feedthrough must be one of {FEEDTHROUGH}, got {feedthrough!r}")
    try:
        zeros = tuple(complex(z) for z in blocking_zeros)
    except (TypeError, ValueError):
        raise IdentificationError(f"blocking_zeros must be a list of numbers, got {blocking_zeros!r}") from None
    if zeros and method != "moesp":
        raise IdentificationError("blocking_zeros are imposed in the B, D fit of method='moesp'; use that method")
    for name, val in (("order", order), ("max_order", max_order), ("horizon", horizon)):
        if val is not None and (isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1):
            raise IdentificationError(f"{name} must be a positive integer, got {val!r}")
    if horizon is None:
        need = max(order or 0, max_order or 0)
        horizon = max(30, need + 1, -(-need // p) + 1)
        fit = (N + 1) // (2 + 4 * (m + p))  # largest s with N - 2 s + 1 >= 4 s (m + p) columns
        horizon = max(min(horizon, fit), need + 1, 2)
    s = int(horizon)
    if s < 2:
        raise IdentificationError(f"horizon must be at least 2 block rows, got {s}")
    kmax = (s - 1) * p
    if order is not None and order > kmax:
        raise IdentificationError(
            f"order {order} needs (horizon - 1) * p >= order, got horizon {s} and p = {p}; "
            f"pass horizon >= {-(-order // p) + 1}"
        )
    rows = 2 * s * (m + p)
    if N - 2 * s + 1 < 2 * rows:
        raise IdentificationError(
            f"the record has {N} samples, too few for {s} block rows with m = {m}, p = {p} "
            f"(need at least {2 * rows + 2 * s - 1}); record longer or pass a smaller horizon"
        )
    input_names = tuple(input_names) or tuple(f"u{i}" for i in range(m))
    output_names = tuple(output_names) or tuple(f"y{i}" for i in range(p))
    if len(input_names) != m or len(output_names) != p:
        raise DimensionError(
            f"got {len(input_names)} input names and {len(output_names)} output names for a record with "
            f"m = {m} inputs and p = {p} outputs"
        )
    both = sorted(set(input_names) & set(output_names))
    if both:
        raise IdentificationError(f"{both} named both as input and as output; a channel is either the drive or a "
                                  f"response")
    _check_excitation(u, input_names, "input", "a noise run needs a broadband drive on every input")
    _check_excitation(y, output_names, "output", "the record does not show that output responding to the drive")

    # step 1: (optionally) remove means, scale channels to unit RMS
    if remove_means:
        u_mean, y_mean = u.mean(axis=0), y.mean(axis=0)
    else:
        u_mean, y_mean = np.zeros(m), np.zeros(p)
    su = np.sqrt(np.mean((u - u_mean) ** 2, axis=0))
    sy = np.sqrt(np.mean((y - y_mean) ** 2, axis=0))
    for name, sc, names in (("input", su, input_names), ("output", sy, output_names)):
        if np.any(sc == 0):
            k = int(np.flatnonzero(sc == 0)[0])
            raise TargetError(
                f"{name} channel {names[k]!r} is constant over the record; expected a signal that varies "
                f"(drive the rig with broadband noise and record every {name})"
            )
    us = (u - u_mean) / su
    ys = (y - y_mean) / sy

    # step 2-3: LQ and SVD
    L, Z = _lq(us, ys, s)
    Uo, sv = _observability_svd(L, s, m, p)
    if order is None:
        n = select_order(sv, max_order=kmax if max_order is None else min(max_order, kmax), gap=gap)
        how = "gap"
    else:
        n = int(order)
        how = "given"

    with_D = feedthrough != "zero"
    if method == "moesp":
        Gamma = Uo[:, :n] * np.sqrt(sv[:n])
        A, C = _ac_from_gamma(Gamma, p)
        B, D, x0 = _fit_BD_x0(A, C, us, ys, with_D=with_D, zeros=zeros)
    else:
        A, B, C, D = _n4sid_ABCD(L, Z, us, ys, s, n, with_D=with_D)
        x0 = fit_initial_state(A, B, C, D, us, ys)

    d_ratio = np.sqrt(np.sum((us @ D.T) ** 2, axis=0) / np.sum(ys**2, axis=0))
    if feedthrough == "zero":
        decision = "zero"
    elif feedthrough == "estimate":
        decision = "estimated"
    elif np.all(d_ratio <= d_tol):
        decision = "zero"
        if method == "moesp":
            B, D, x0 = _fit_BD_x0(A, C, us, ys, with_D=False, zeros=zeros)
        else:
            A, B, C, D = _n4sid_ABCD(L, Z, us, ys, s, n, with_D=False)
            x0 = fit_initial_state(A, B, C, D, us, ys)
    else:
        decision = "estimated"

    # undo the scaling: u_s = (u - u_mean)/su, y_s = (y - y_mean)/sy; the means are offsets of the record
    Bp = B / su[None, :]
    Cp = C * sy[:, None]
    Dp = D * sy[:, None] / su[None, :]
    yhat = lsim(A, Bp, Cp, Dp, u - u_mean, x0=x0)[0] + y_mean
    return IdentifiedModel(
        A=A,
        B=Bp,
        C=Cp,
        D=Dp,
        ts=ts,
        order=n,
        order_selected=how,
        singular_values=sv,
        method=method,
        horizon=s,
        feedthrough=decision,
        d_ratio=d_ratio,
        fit_vaf=vaf(y, yhat),
        x0=x0,
        input_names=input_names,
        output_names=output_names,
        blocking_zeros=zeros,
    )


def _n4sid_ABCD(L, Z, u, y, s, n, *, with_D):
    """N4SID state-sequence route: oblique projection, SVD, states, one least squares (cross-check)."""
    m, p = u.shape[1], y.shape[1]
    i1, i2 = s * m, 2 * s * m + s * p
    L22 = L[i1:i2, i1:i2]
    L32 = L[i2:, i1:i2]
    # O = L32 L22^+ Z: the part of Y_f predicted by the past along U_f
    W = np.linalg.lstsq(L22.T, L32.T, rcond=1e-12)[0].T
    O = W @ Z
    Uo, sv, Vt = np.linalg.svd(O, full_matrices=False)
    X = np.sqrt(sv[:n])[:, None] * Vt[:n]  # (n, cols): states at times s .. s + cols - 1
    cols = X.shape[1]
    uk = u[s : s + cols].T
    yk = y[s : s + cols].T
    reg = np.vstack([X[:, :-1], uk[:, :-1]])
    AB = np.linalg.lstsq(reg.T, X[:, 1:].T, rcond=None)[0].T
    A, B = AB[:, :n], AB[:, n:]
    if with_D:
        CD = np.linalg.lstsq(reg.T, yk[:, :-1].T, rcond=None)[0].T
        C, D = CD[:, :n], CD[:, n:]
    else:
        C = np.linalg.lstsq(X[:, :-1].T, yk[:, :-1].T, rcond=None)[0].T
        D = np.zeros((p, m))
    return A, B, C, D


def validate(model: IdentifiedModel, u: ArrayLike, y: ArrayLike, *, nperseg: int | None = None, fit_x0: bool = True,
             remove_means: bool = False) -> Validation:
    """Free-run validation on a record not used for identification.

    Parameters
    ----------
    model : IdentifiedModel
    u, y : array_like, shapes (N, m), (N, p)
        Validation record (same channels and sampling time as the identification record).
    nperseg : int, optional
        Segment length of the H1 estimate (:func:`studio.frf.estimate_frf`); default the power of two
        nearest below N / 4 (lightly damped slow modes need the resolution more than the averaging).
    fit_x0 : bool
        Fit the initial state by least squares (default) or start from zero.
    remove_means : bool
        Compare around the record means (use when the model was identified with ``remove_means=True``).

    Returns
    -------
    Validation
        VAF per output (paper's definition), the free-run output, the H1 FRF of the record and the
        model's FRF on the same grid.
    """
    u, y = _check_pair(u, y)
    check_shape("u", u, (None, model.m))
    check_shape("y", y, (None, model.p))
    u0 = u - u.mean(axis=0) if remove_means else u
    y_mean = y.mean(axis=0) if remove_means else np.zeros(y.shape[1])
    if fit_x0:
        x0 = fit_initial_state(model.A, model.B, model.C, model.D, u0, y - y_mean)
    else:
        x0 = np.zeros(model.n)
    yhat = lsim(model.A, model.B, model.C, model.D, u0, x0=x0)[0] + y_mean
    if nperseg is None:  # resolve slow modes: about 4 segments' worth of averaging (7 at 50 % overlap)
        nperseg = int(2 ** np.floor(np.log2(max(u.shape[0] / 4, 16))))
    est = estimate_frf(u, y, ts=model.ts, nperseg=nperseg, detrend=remove_means)
    fine = np.geomspace(est.freqs[1], est.freqs[-1], 600)
    return Validation(
        vaf=vaf(y, yhat),
        yhat=yhat,
        y=y,
        x0=x0,
        frf=est,
        H_model=model.frf(est.freqs),
        freqs_fine=fine,
        H_fine=model.frf(fine),
        ts=model.ts,
        input_names=model.input_names,
        output_names=model.output_names,
    )


def to_discrete_plant(model: IdentifiedModel, *, require_zero_D: bool = True) -> DiscretePlant:
    """The identified model as a :class:`studio.discretize.DiscretePlant` (``method="identified"``).

    Raises :class:`studio.errors.StructureError` if ``D`` is nonzero and ``require_zero_D``: the
    sliding-mode design of the paper assumes ``y = C x`` (docs/paper.md (1)).
    """
    if require_zero_D and np.any(model.D != 0):
        raise StructureError(
            f"the identified model has a direct feedthrough D (rms(D u)/rms(y) = "
            f"{np.round(model.d_ratio, 4).tolist()}); the method needs y = C x (relative degree one); "
            f"check the record (aliasing, sensor timing) or identify with feedthrough='zero'"
        )
    return DiscretePlant(
        A=model.A,
        B=model.B,
        C=model.C,
        D=model.D,
        Ts=model.ts,
        params={},
        state_names=tuple(f"x{i + 1}" for i in range(model.n)),
        input_names=model.input_names,
        output_names=model.output_names,
        method="identified",
    )
