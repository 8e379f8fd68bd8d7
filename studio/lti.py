"""Layer *lti* (beside :mod:`studio.discretize`): the package's one simulator of a single discrete LTI system.

    x[k+1] = A x[k] + B u[k],   y[k] = C x[k] + D u[k],   x[0] = x0,   k = 0 .. N-1

(docs/paper.md (1) with ``D = 0``; the closed loops of :mod:`studio.loop` have a feed-through). One simulator,
:func:`run_recursion`, with :func:`lsim` its outputs on top, and the finite-horizon Gramian
:func:`finite_gramian` (the end-of-horizon correction of :mod:`studio.feedforward`, the noise variances
of :mod:`studio.noise`):

* :func:`run_recursion` -- the state recursion ``s[k+1] = F s[k] + G w[k]``, returning the N + 1
  states; the feed-forward designs (:mod:`studio.feedforward`) run their forward and time-reversed
  sweeps through it;
* :func:`lsim` -- states and outputs of ``(A, B, C, D)`` driven by ``u`` (N, m), the states from
  :func:`run_recursion` and ``y = C x + D u`` from them: the closed-loop run of
  :mod:`studio.simulate`, the target through the system in the pipeline, model outputs in
  :mod:`studio.identify` (fit and validation) and the simulated rig of :mod:`studio.twr`.

Why not a library: ``scipy.signal.dlsim`` and ``control.forced_response`` step through time in a Python
loop. :func:`run_recursion` vectorises the recursion by blocks instead (one matrix product with the
lifted block-Toeplitz map per block of 128 steps, only the block boundary states propagated
sequentially): plain NumPy, no compiled extension. Measured side by side in one process (4 states,
1 input, 120,000 steps, one thread): 10 ms, against 470 ms for ``dlsim``, 145 ms for a NumPy loop over
time and 11 ms for the numba kernel of :mod:`studio.kernels` on one sample; outputs equal to ``dlsim`` to
1.3e-15 of their peak. Rounding: the blocks sum the same terms as the loop in another order and
multiply block boundary states by ``A^j`` (j <= 128), so strong transient growth ``max_k ||A^k||`` costs
more digits than in the loop. Against a long-double loop: the quarter car system, the identified model
and the three closed loops of problems/quarter_car_paper.toml (transient gain up to 1.8e3 for smc_seo)
are within 2.3e-14 of the peak over 12,000 steps; a contrived 6-state system with transient gain 1e3
gives 1.3e-9 by blocks against 2.2e-11 by the loop. tests/test_lti.py checks 1e-12 against ``dlsim``
and the loop written out, on well-conditioned systems up to spectral radius 0.9995 and on a double
integrator. Many systems at once (the verifier over the parameter box) are a different problem, solved
by the numba kernels of :mod:`studio.kernels` (:func:`studio.kernels.simulate_lti`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .errors import DimensionError, TargetError, check_shape

__all__ = ["lsim", "run_recursion", "finite_gramian"]


def run_recursion(F: np.ndarray, G: np.ndarray, w: np.ndarray, s0: np.ndarray, *, block: int = 128) -> np.ndarray:
    """Exact recursion ``s[k+1] = F s[k] + G w[k]``, k = 0..N-1; returns s, shape (N+1, ns).

    Vectorised by blocks: within a block of length L the zero-state response is one matrix product with
    the lifted (block-Toeplitz) map, and only the block boundary states are propagated sequentially
    (N / L small steps). Same arithmetic as the plain loop up to rounding; for Schur-stable F (all uses
    here: stable model parts, closed-loop LQ dynamics, the time-reversed unstable part) the rounding does
    not accumulate.
    """
    F = np.asarray(F, float)
    G = np.asarray(G, float)
    w = np.asarray(w, float)
    N = w.shape[0]
    ns = F.shape[0]
    nw = G.shape[1]
    out = np.empty((N + 1, ns))
    out[0] = s0
    if N == 0:
        return out
    if N <= 2 * block:
        s = np.array(s0, float)
        Gw = w @ G.T
        for k in range(N):
            s = F @ s + Gw[k]
            out[k + 1] = s
        return out
    L = block
    nb = -(-N // L)
    wp = np.zeros((nb * L, nw))
    wp[:N] = w
    # powers F^0..F^L and Markov blocks F^j G
    Pw = np.empty((L + 1, ns, ns))
    Pw[0] = np.eye(ns)
    for j in range(1, L + 1):
        Pw[j] = F @ Pw[j - 1]
    Mk = Pw[:L] @ G  # (L, ns, nw): F^j G
    # lifted map: state j+1 (j = 0..L-1) from inputs i <= j:  F^(j-i) G
    T = np.zeros((L, ns, L, nw))
    for j in range(L):
        T[j, :, : j + 1, :] = np.transpose(Mk[j::-1], (1, 0, 2))
    T = T.reshape(L * ns, L * nw)
    Z = (wp.reshape(nb, L * nw) @ T.T).reshape(nb, L, ns)  # zero-state response, states 1..L of each block
    sb = np.empty((nb, ns))
    s = np.array(s0, float)
    FL = Pw[L]
    for b in range(nb):
        sb[b] = s
        s = FL @ s + Z[b, L - 1]
    X = np.einsum("jkl,bl->bjk", Pw[1:], sb) + Z  # (nb, L, ns)
    out[1:] = X.reshape(nb * L, ns)[:N]
    return out


def lsim(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None, u: ArrayLike, *,
         x0: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Response of one discrete LTI system: ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]``.

    Parameters
    ----------
    A, B, C : array_like, shapes (n, n), (n, m), (p, n)
    D : array_like, shape (p, m), or None for zero
    u : array_like, shape (N, m)
        Input, time along axis 0 (one column per input channel).
    x0 : array_like, shape (n,), optional
        Initial state ``x[0]`` (default zero).

    Returns
    -------
    y : ndarray, shape (N, p)
        Outputs at k = 0 .. N-1 (``y[0] = C x0 + D u[0]``).
    x : ndarray, shape (N, n)
        States at k = 0 .. N-1 (``x[0] = x0``; the state after the last input is not returned).

    Raises
    ------
    DimensionError
        A matrix, ``u`` or ``x0`` of the wrong shape (``u`` must be 2-D even for one input).
    TargetError
        ``u`` or ``x0`` holds NaN or inf.
    """
    A = np.asarray(A, dtype=float)
    check_shape("A", A, (None, None))
    n = A.shape[0]
    check_shape("A", A, (n, n))
    B = np.asarray(B, dtype=float)
    check_shape("B", B, (n, None))
    m = B.shape[1]
    C = np.asarray(C, dtype=float)
    check_shape("C", C, (None, n))
    p = C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float)
    check_shape("D", D, (p, m))
    u = np.asarray(u, dtype=float)
    if u.ndim != 2 or u.shape[1] != m:
        raise DimensionError(
            f"u has shape {u.shape}, expected (N, {m}) with time along axis 0 and one column per input; "
            f"for a single input pass u.reshape(-1, 1)"
        )
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
    check_shape("x0", x0, (n,))
    for name, arr in (("u", u), ("x0", x0)):
        if not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise TargetError(f"{name} contains NaN or inf (first at index {tuple(int(i) for i in bad)}); "
                              f"expected finite values; remove or interpolate the missing samples")
    N = u.shape[0]
    if n == 0:
        return u @ D.T, np.zeros((N, 0))
    x = run_recursion(A, B, u, x0)[:N]
    return x @ C.T + u @ D.T, x


def finite_gramian(A: ArrayLike, Q: ArrayLike, steps: int) -> np.ndarray:
    """``W_N = sum_{k=0}^{N-1} A^k Q A^kᵀ``: the state covariance after N steps of ``x+ = A x + w``, cov(w) = Q.

    By doubling (``W_2a = W_a + A^a W_a A^aᵀ``, binary digits of N): ``log2 N`` products, exact up to
    rounding whatever the spectral radius (for a mode on the unit circle ``W_N`` grows linearly in N).
    """
    A = np.asarray(A, dtype=float)
    Q = np.asarray(Q, dtype=float)
    n = A.shape[0]
    check_shape("A", A, (n, n))
    check_shape("Q", Q, (n, n))
    if int(steps) < 0:
        raise DimensionError(f"steps must be >= 0, got {steps}")
    W = np.zeros((n, n))
    P = np.eye(n)  # A^(steps already summed)
    Wa, Aa = Q.copy(), A.copy()  # W_a and A^a for a = 2^j
    N = int(steps)
    while N:
        if N & 1:
            W = W + P @ Wa @ P.T
            P = P @ Aa
        N >>= 1
        if N:
            Wa = Wa + Aa @ Wa @ Aa.T
            Aa = Aa @ Aa
    return 0.5 * (W + W.T)
