"""The numba kernels of the batched simulation: many closed loops over many parameter points at once.

The numba code of the simulations: the linear kernel (:func:`simulate_lti`), the rig kernel
(:func:`simulate_loops`, with the rig effects of :mod:`studio.rig`), its variant calling compiled
nonlinear plant terms (:func:`compile_casadi` of the source that :func:`studio.symbolic.numba_source`
writes), and the thread helpers that run ranges of samples in parallel. The one other use of numba is the
interior-point kernel of the constrained feed-forward (``studio.feedforward._ipm_kernel``). Signals are
``(sample, time, channel)``.

* :func:`simulate_lti` -- many discrete LTI systems ``x[k+1] = A_s x[k] + B_s w[k]``,
  ``y[k] = C_s x[k] + D_s w[k]`` driven by one shared exogenous input ``(N, nw)`` or one per sample
  ``(S, N, nw)``. A numba kernel (``nogil``) runs ranges of samples in parallel threads; inside a chunk the
  samples are the innermost, contiguous axis ("batch-last"), so the compiler vectorises across samples.
* :func:`simulate_loops` -- closed loops built by :func:`studio.loop.closed_loop` (inputs
  ``w = [u_ff; r]``, outputs ``[y; u_total]``), stacked by :func:`stack_loops`, with what a real rig adds:
  actuator stroke saturation and a velocity (rate) limit on the total drive, seeded measurement noise on
  the outputs the controller sees, and optional nonlinear plant terms.

The rig path never rebuilds the plant/controller interconnection. It works on the closed-loop matrices
from :func:`studio.loop.closed_loop` and expresses each rig effect as an exact correction of the closed
loop's exogenous input:

* saturation: the applied drive ``u = sat(v)`` of the commanded total ``v`` is obtained by adding
  ``delta = D_uu^{-1} (sat(v) - v)`` to the feed-forward input (``D_uu`` is the closed loop's
  ``u_ff -> u_total`` feed-through, the identity for a strictly proper plant);
* anti-windup: a controller fed the drive applied (``Baw``, docs/methods.md §9) gets the deficit
  ``Δ = sat(v) - v`` in its states, ``Baw_cl Δ`` with ``Baw_cl = [0; Baw]`` of
  :attr:`studio.loop.ClosedLoop.Baw` (:attr:`LoopStack.Baw`); the feed-forward channel does not reach
  the controller states, so the two corrections add without interfering;
* measurement noise ``n`` and a nonlinear output term ``g(x)``: the controller sees
  ``e_y = y + g + n - r``, i.e. the loop is driven by ``r_eff = r - g - n``;
* a nonlinear state term ``f_c(x, u)`` of the continuous plant ``dx/dt = A_c x + B_c u + f_c``: held
  constant over a sample like an input (ZOH), it adds ``Gamma f_c(x[k], u[k])`` with
  ``Gamma = int_0^Ts exp(A_c t) dt`` (:func:`studio.rig.zoh_gamma`) to the plant states (the first ``n``
  closed-loop states).

Why by hand: ``scipy.signal.dlsim`` and ``control.forced_response`` loop in Python, one system at a time
(ecosystem.md: ~1300 s for 1000 samples x 120k steps, against ~3 s here on two cores).

See docs/methods.md §3.3 (the verifier simulates the same augmented matrices the certificate uses) and §6.
"""

from __future__ import annotations

import functools
import math
import os
import types
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import DimensionError, ProblemError, StructureError
from .symbolic import numba_source

if TYPE_CHECKING:
    import casadi as ca

    from .loop import ClosedLoop

try:  # numba is a declared dependency; the import guard only gives a clear message if it is missing
    import numba as nb
except ImportError as exc:  # pragma: no cover - exercised only on a broken install
    raise ImportError(
        "studio.kernels needs numba (a dependency of studio); install it with `pip install numba`"
    ) from exc

__all__ = [
    "threads",
    "simulate_lti",
    "compile_casadi",
    "LoopStack",
    "stack_loops",
    "BatchSimulation",
    "simulate_loops",
    "rig_kernel",
    "RunStatistics",
    "run_statistics",
]


_MAX_CHUNK = 32


def _as_float(name, a):
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DimensionError(f"{name} must be a numeric array; got {type(a).__name__}") from exc
    if not np.all(np.isfinite(arr)):
        raise DimensionError(
            f"{name} contains NaN or inf; expected finite numbers; replace or remove the bad entries"
        )
    return arr


def threads() -> int:
    """Worker threads of the kernels: ``STUDIO_THREADS`` if set, else the number of CPUs."""
    env = os.environ.get("STUDIO_THREADS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise ProblemError(f"STUDIO_THREADS must be an integer, got {env!r}") from None
    return max(1, os.cpu_count() or 1)


def _chunk_size(S, nthreads):
    nchunks = nthreads * max(1, math.ceil(S / (nthreads * _MAX_CHUNK)))
    return max(1, math.ceil(S / nchunks))


def _run_ranges(kernel, S, args):
    """Run ``kernel(*args, s_begin, s_end)`` on contiguous sample ranges in parallel threads.

    The kernels release the GIL (``nogil``), so threads run them truly in parallel; each thread owns
    its samples' rows of the output arrays.
    """
    nthreads = min(threads(), S)
    if nthreads <= 1:
        kernel(*args, 0, S)
        return
    bounds = np.linspace(0, S, nthreads + 1).round().astype(int)
    with ThreadPoolExecutor(max_workers=nthreads) as pool:
        futures = [pool.submit(kernel, *args, int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        for f in futures:
            f.result()


# --------------------------------------------------------------------------------------------------
# linear kernel
# --------------------------------------------------------------------------------------------------
@nb.njit(nogil=True, cache=True)
def _batch_last(M, s0, L):  # pragma: no cover - compiled
    """Samples ``s0 .. s0+L-1`` of the stack ``M`` (S, a, b) as an (a, b, L) array: the sample is the
    innermost, contiguous axis of the kernels ("batch-last"). Called once per chunk, outside the time loop."""
    a = M.shape[1]
    b = M.shape[2]
    out = np.empty((a, b, L))
    for l in range(L):
        for i in range(a):
            for j in range(b):
                out[i, j, l] = M[s0 + l, i, j]
    return out


@nb.njit(nogil=True, cache=True)
def _lti_kernel(A, B, C, D, w, x0, y, chunk, s_begin, s_end):  # pragma: no cover - compiled
    nx = A.shape[1]
    nw = B.shape[2]
    ny = C.shape[1]
    N = y.shape[1]
    w_per_sample = w.shape[0] > 1
    for s0 in range(s_begin, s_end, chunk):
        L = min(chunk, s_end - s0)
        At = _batch_last(A, s0, L)
        Bt = _batch_last(B, s0, L)
        Ct = _batch_last(C, s0, L)
        Dt = _batch_last(D, s0, L)
        x = np.empty((nx, L))
        xn = np.empty((nx, L))
        wl = np.empty((nw, L))
        acc = np.empty(L)
        for l in range(L):
            for i in range(nx):
                x[i, l] = x0[s0 + l, i]
        for k in range(N):
            if w_per_sample:
                for j in range(nw):
                    for l in range(L):
                        wl[j, l] = w[s0 + l, k, j]
            else:
                for j in range(nw):
                    wk = w[0, k, j]
                    for l in range(L):
                        wl[j, l] = wk
            for i in range(ny):
                for l in range(L):
                    acc[l] = 0.0
                for j in range(nx):
                    for l in range(L):
                        acc[l] += Ct[i, j, l] * x[j, l]
                for j in range(nw):
                    for l in range(L):
                        acc[l] += Dt[i, j, l] * wl[j, l]
                for l in range(L):
                    y[s0 + l, k, i] = acc[l]
            for i in range(nx):
                for l in range(L):
                    xn[i, l] = 0.0
                for j in range(nx):
                    for l in range(L):
                        xn[i, l] += At[i, j, l] * x[j, l]
                for j in range(nw):
                    for l in range(L):
                        xn[i, l] += Bt[i, j, l] * wl[j, l]
            x, xn = xn, x


def _own(a):
    """C-contiguous, aligned, writable float64 (one array type per kernel signature: no recompiles)."""
    return np.require(a, dtype=np.float64, requirements=["C", "A", "W"])


def _stack(name, a, S, shape2):
    arr = _as_float(name, a)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != shape2 or arr.shape[0] not in (1, S):
        exp = f"({S}, {shape2[0]}, {shape2[1]}) or ({shape2[0]}, {shape2[1]})"
        raise DimensionError(
            f"{name} has shape {np.shape(a)}, expected {exp}; stack one matrix per sample on axis 0"
        )
    return _own(np.broadcast_to(arr, (S,) + shape2))


def _exogenous(name, w, S, nw):
    arr = _as_float(name, w)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[2] != nw or arr.shape[0] not in (1, S) or arr.shape[1] < 1:
        raise DimensionError(
            f"{name} has shape {np.shape(w)}, expected (N, {nw}) shared by all samples or "
            f"({S}, N, {nw}) one per sample (signals are (time, channels))"
        )
    return _own(arr)


def simulate_lti(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike, w: ArrayLike, *,
                 x0: ArrayLike | None = None) -> np.ndarray:
    """Simulate S discrete LTI systems at once.

    ``x_s[k+1] = A_s x_s[k] + B_s w_s[k]``, ``y_s[k] = C_s x_s[k] + D_s w_s[k]``, ``k = 0..N-1``.

    Parameters
    ----------
    A, B, C, D : array_like, shapes (S, nx, nx), (S, nx, nw), (S, ny, nx), (S, ny, nw)
        Stacked system matrices; any of them may be given unstacked (2-D) to share it.
    w : array_like, shape (N, nw) or (S, N, nw)
        Exogenous input, shared by all samples or one per sample.
    x0 : array_like, shape (nx,) or (S, nx), optional
        Initial states (zero by default).

    Returns
    -------
    y : ndarray, shape (S, N, ny)
    """
    A = _as_float("A", A)
    if A.ndim == 2:
        A = A[None]
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise DimensionError(f"A has shape {A.shape}, expected (S, nx, nx) or (nx, nx)")
    nx = A.shape[1]
    shapes = [np.shape(M) for M in (B, C, D, w)]
    S = max([A.shape[0]] + [s[0] for s in shapes[:3] if len(s) == 3] + [
        shapes[3][0] if len(shapes[3]) == 3 else 1])
    Bm = np.asarray(B, dtype=float)
    Cm = np.asarray(C, dtype=float)
    if Bm.ndim not in (2, 3) or Cm.ndim not in (2, 3):
        raise DimensionError(
            f"B and C must be 2-D or stacked 3-D arrays; got shapes {Bm.shape} and {Cm.shape}"
        )
    nw = Bm.shape[-1]
    ny = Cm.shape[-2]
    A = _stack("A", A, S, (nx, nx))
    B = _stack("B", B, S, (nx, nw))
    C = _stack("C", C, S, (ny, nx))
    D = _stack("D", D, S, (ny, nw))
    w = _exogenous("w", w, S, nw)
    N = w.shape[1]
    if x0 is None:
        x0 = np.zeros((S, nx))
    else:
        x0 = _as_float("x0", x0)
        if x0.ndim == 1:
            x0 = x0[None]
        if x0.shape[1:] != (nx,) or x0.shape[0] not in (1, S):
            raise DimensionError(f"x0 has shape {x0.shape}, expected ({nx},) or ({S}, {nx})")
        x0 = _own(np.broadcast_to(x0, (S, nx)))
    y = np.empty((S, N, ny))
    nthreads = min(threads(), S)
    _run_ranges(_lti_kernel, S, (A, B, C, D, w, x0, y, _chunk_size(S, nthreads)))
    return y


def compile_casadi(fun: ca.Function, *, name: str = "f") -> Callable:
    """Translate a scalar-expression (SX) ``casadi.Function`` into a numba function.

    The result has the signature ``g(in_0, ..., in_{k-1}, out)`` with 1-D float arrays: each input
    holds the dense entries of the CasADi input (column-major), ``out`` receives the dense entries of
    the single output (source by :func:`studio.symbolic.numba_source`). Supported: arithmetic, powers,
    elementary functions, min/max, comparisons and ``if_else``; anything else raises
    :class:`ProblemError`.
    """
    import casadi as ca

    if not isinstance(fun, ca.Function):
        raise ProblemError(f"expected a casadi.Function, got {type(fun).__name__}")
    if fun.n_out() != 1:
        raise ProblemError(f"the nonlinear term {fun.name()} must have one output, got {fun.n_out()}")
    if not fun.is_a("SXFunction"):
        try:
            fun = fun.expand()
        except Exception as exc:  # noqa: BLE001 - casadi raises RuntimeError subclasses
            raise ProblemError(
                f"the nonlinear term {fun.name()} cannot be expanded to scalar operations: {exc}"
            ) from exc
    src = numba_source(fun, name=name)
    namespace = {"math": math, "np": np}
    exec(compile(src, f"<studio nonlinear term {name}>", "exec"), namespace)  # noqa: S102 - generated
    return nb.njit(cache=False)(namespace[name])


@nb.njit(cache=True)
def _no_state_term(x, u, theta, out):  # pragma: no cover - compiled
    return


@nb.njit(cache=True)
def _no_output_term(x, theta, out):  # pragma: no cover - compiled
    return


# --------------------------------------------------------------------------------------------------
# closed loops
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoopStack:
    """Closed loops of one controller structure at S parameter points, stacked on axis 0.

    Matrices as returned by :func:`studio.loop.closed_loop`: inputs ``w = [u_ff (m); r (p)]``, outputs
    ``[y (p); u_total (m)]``, states ``[plant (n); controller (nc)]``; ``Baw`` (S, nx, m) the states'
    input of the drive deficit (:attr:`studio.loop.ClosedLoop.Baw`), None if no loop has anti-windup.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    n: int
    m: int
    p: int
    params: tuple = ()
    Gamma: np.ndarray | None = None
    Baw: np.ndarray | None = None

    def __post_init__(self):
        S, nx, _ = np.shape(self.A)
        for name, M, shape in (("A", self.A, (S, nx, nx)), ("B", self.B, (S, nx, self.m + self.p)),
                               ("C", self.C, (S, self.p + self.m, nx)),
                               ("D", self.D, (S, self.p + self.m, self.m + self.p))):
            if np.shape(M) != shape:
                raise DimensionError(f"LoopStack.{name} has shape {np.shape(M)}, expected {shape}")
            object.__setattr__(self, name, readonly(M))
        if not 0 < self.n <= nx:
            raise DimensionError(f"LoopStack.n = {self.n} must lie in 1..{nx}")
        if self.Gamma is not None:
            if np.shape(self.Gamma) != (S, self.n, self.n):
                raise DimensionError(
                    f"LoopStack.Gamma has shape {np.shape(self.Gamma)}, expected {(S, self.n, self.n)}"
                )
            object.__setattr__(self, "Gamma", readonly(self.Gamma))
        if self.Baw is not None:
            if np.shape(self.Baw) != (S, nx, self.m):
                raise DimensionError(f"LoopStack.Baw has shape {np.shape(self.Baw)}, expected {(S, nx, self.m)}")
            object.__setattr__(self, "Baw", readonly(self.Baw))
        object.__setattr__(self, "params", tuple(dict(p) for p in self.params))

    @property
    def S(self) -> int:
        return self.A.shape[0]

    @property
    def nx(self) -> int:
        return self.A.shape[1]


def stack_loops(loops: Sequence[ClosedLoop], *, params: Sequence[Mapping[str, float]] = (),
                Gamma: Sequence[np.ndarray] | None = None) -> LoopStack:
    """Stack closed loops from :func:`studio.loop.closed_loop` (one per parameter point).

    Every loop must have the same sizes ``n, nc, m, p``. Only the outputs ``[y; u]`` (the first
    ``p + m`` rows of ``C`` and ``D``) are kept; ``e_y = y - r`` is recomputed from them. The loops'
    anti-windup inputs (:attr:`studio.loop.ClosedLoop.Baw`) are stacked, zero for a loop without.

    Parameters
    ----------
    loops : sequence of ClosedLoop
    params : sequence of mappings, optional
        The parameter values of each loop (kept for tables).
    Gamma : sequence of (n, n) arrays, optional
        :func:`studio.rig.zoh_gamma` of each point's continuous A (needed for nonlinear state terms).
    """
    if len(loops) == 0:
        raise DimensionError("stack_loops needs at least one closed loop; got none")
    sizes = {(cl.n, cl.nc, cl.m, cl.p) for cl in loops}
    if len(sizes) != 1:
        raise DimensionError(
            f"the closed loops have different sizes (n, nc, m, p) {sorted(sizes)}; stack loops of one "
            f"controller structure only"
        )
    n, _, m, p = sizes.pop()
    A = np.stack([np.asarray(cl.A, dtype=float) for cl in loops])
    B = np.stack([np.asarray(cl.B, dtype=float) for cl in loops])
    C = np.stack([np.asarray(cl.C, dtype=float)[: p + m] for cl in loops])
    D = np.stack([np.asarray(cl.D, dtype=float)[: p + m] for cl in loops])
    Baw = None
    if any(getattr(cl, "Baw", None) is not None for cl in loops):
        nx = A.shape[1]
        Baw = np.stack([np.zeros((nx, m)) if getattr(cl, "Baw", None) is None else np.asarray(cl.Baw, float)
                        for cl in loops])
    return LoopStack(A=A, B=B, C=C, D=D, n=n, m=m, p=p, params=tuple(params),
                     Gamma=None if Gamma is None else np.stack([np.asarray(g, float) for g in Gamma]), Baw=Baw)


@dataclass(frozen=True)
class BatchSimulation:
    """Result of :func:`simulate_loops`: signals ``(sample, time, channel)``.

    Attributes
    ----------
    y : (S, N, p) true plant outputs (without measurement noise)
    u : (S, N, m) applied drive (after rate limit and saturation)
    r : (N, p) or (S, N, p) target
    y_measured : (S, N, p) outputs with measurement noise (``None`` without noise)
    limited : (S,) number of steps at which a limit changed the drive
    ts : sampling time in s
    """

    y: np.ndarray
    u: np.ndarray
    r: np.ndarray
    y_measured: np.ndarray | None
    limited: np.ndarray
    ts: float

    @property
    def e(self) -> np.ndarray:
        """Tracking error ``y - r`` of the true outputs, (S, N, p)."""
        return self.y - (self.r if self.r.ndim == 3 else self.r[None])


def _rig_kernel_py(A, B, C, D, Duu_inv, Baw, has_aw, w, noise, has_noise, umin, umax, rate_step, u_init, theta,
                   E, has_f, has_g, n, m, p, y, u_out, limited, chunk, s_begin,
                   s_end):  # pragma: no cover - compiled
    """The rig loop for samples ``s_begin .. s_end-1``; see :func:`simulate_loops` for the algebra.

    Chunks of samples run side by side with the sample as the innermost, contiguous axis
    ("batch-last"), as in :func:`_lti_kernel`. One function on purpose: numba reference-counts every
    array argument of a call, so helper calls inside the time loop would cost more than the arithmetic.
    The nonlinear terms are the globals ``_output_term`` and ``_state_term``: the module's kernel
    :data:`_rig_kernel` sees the no-op functions and is cached on disk; :func:`_rig_kernel_for` compiles
    a copy whose globals are a set of compiled terms (once per set and process). The drive correction
    ``delta`` is computed at every step; where no limit acts it is exactly zero, so unlimited samples
    follow the linear recursion bit for bit.
    """
    nx = A.shape[1]
    nw = m + p
    ny = p + m
    N = y.shape[1]
    nf = E.shape[2]
    use_rate = rate_step.shape[0] > 0
    w_per_sample = w.shape[0] > 1
    for s0 in range(s_begin, s_end, chunk):
        L = min(chunk, s_end - s0)
        At = _batch_last(A, s0, L)
        Bt = _batch_last(B, s0, L)
        Ct = _batch_last(C, s0, L)
        Dt = _batch_last(D, s0, L)
        Dui = _batch_last(Duu_inv, s0, L)
        Awt = _batch_last(Baw, s0, L)
        Et = _batch_last(E, s0, L)
        x = np.zeros((nx, L))
        xn = np.empty((nx, L))
        weff = np.empty((nw, L))
        out = np.empty((ny, L))
        ucmd = np.empty((m, L))
        uprev = np.empty((m, L))
        for j in range(m):
            for l in range(L):
                uprev[j, l] = u_init[j]
        dlt = np.empty((m, L))
        G = np.zeros((p, L))
        F = np.zeros((nf, L))
        acc = np.empty(L)
        xp = np.empty(n)
        gv = np.zeros(p)
        fv = np.zeros(nf)
        uv = np.empty(m)
        count = np.zeros(L, dtype=np.int64)
        for k in range(N):
            if has_g:
                for l in range(L):
                    for i in range(n):
                        xp[i] = x[i, l]
                    _output_term(xp, theta[s0 + l], gv)
                    for i in range(p):
                        G[i, l] = gv[i]
            # closed-loop input corrected for output terms and noise: r_eff = r - g - noise
            for j in range(nw):
                if w_per_sample:
                    for l in range(L):
                        weff[j, l] = w[s0 + l, k, j]
                else:
                    wk = w[0, k, j]
                    for l in range(L):
                        weff[j, l] = wk
            for j in range(p):
                for l in range(L):
                    weff[m + j, l] -= G[j, l]
                if has_noise:
                    for l in range(L):
                        weff[m + j, l] -= noise[s0 + l, k, j]
            for i in range(ny):
                for l in range(L):
                    acc[l] = 0.0
                for j in range(nx):
                    for l in range(L):
                        acc[l] += Ct[i, j, l] * x[j, l]
                for j in range(nw):
                    for l in range(L):
                        acc[l] += Dt[i, j, l] * weff[j, l]
                for l in range(L):
                    out[i, l] = acc[l]
            # rate limit, then stroke limit, of the commanded total drive
            for j in range(m):
                for l in range(L):
                    v = out[p + j, l]
                    ucmd[j, l] = v
                    if use_rate:
                        v = min(max(v, uprev[j, l] - rate_step[j]), uprev[j, l] + rate_step[j])
                    v = min(max(v, umin[j]), umax[j])
                    uprev[j, l] = v
                    u_out[s0 + l, k, j] = v
            for l in range(L):
                hit = False
                for j in range(m):
                    if uprev[j, l] != ucmd[j, l]:
                        hit = True
                if hit:
                    count[l] += 1
            for i in range(m):
                for l in range(L):
                    acc[l] = 0.0
                for j in range(m):
                    for l in range(L):
                        acc[l] += Dui[i, j, l] * (uprev[j, l] - ucmd[j, l])
                for l in range(L):
                    dlt[i, l] = acc[l]
            for j in range(m):
                for l in range(L):
                    weff[j, l] += dlt[j, l]  # delta enters through the feed-forward channel
            for i in range(p):
                for l in range(L):
                    acc[l] = out[i, l]
                for j in range(m):
                    for l in range(L):
                        acc[l] += Dt[i, j, l] * dlt[j, l]
                for l in range(L):
                    y[s0 + l, k, i] = acc[l] + G[i, l]
            if has_f:
                for l in range(L):
                    for i in range(n):
                        xp[i] = x[i, l]
                    for j in range(m):
                        uv[j] = uprev[j, l]
                    _state_term(xp, uv, theta[s0 + l], fv)
                    for j in range(nf):
                        F[j, l] = fv[j]
            for i in range(nx):
                for l in range(L):
                    acc[l] = 0.0
                for j in range(nx):
                    for l in range(L):
                        acc[l] += At[i, j, l] * x[j, l]
                for j in range(nw):
                    for l in range(L):
                        acc[l] += Bt[i, j, l] * weff[j, l]
                if i < n:
                    for j in range(nf):
                        for l in range(L):
                            acc[l] += Et[i, j, l] * F[j, l]
                if has_aw:  # the controller states are fed the drive applied (anti-windup)
                    for j in range(m):
                        for l in range(L):
                            acc[l] += Awt[i, j, l] * (uprev[j, l] - ucmd[j, l])
                for l in range(L):
                    xn[i, l] = acc[l]
            x, xn = xn, x
        for l in range(L):
            limited[s0 + l] = count[l]


_state_term = _no_state_term
_output_term = _no_output_term
_rig_kernel = nb.njit(nogil=True, cache=True)(_rig_kernel_py)


def _rig_kernel_for(f_fun, g_fun):
    """The rig kernel calling the compiled nonlinear terms ``f_fun(x, u, theta, out)`` and
    ``g_fun(x, theta, out)``: the same code with other globals, compiled (not cached) on first call."""
    glb = dict(_rig_kernel_py.__globals__)
    glb["_state_term"] = f_fun
    glb["_output_term"] = g_fun
    fn = types.FunctionType(_rig_kernel_py.__code__, glb, "_rig_kernel_nonlinear")
    return nb.njit(nogil=True)(fn)


@functools.cache
def rig_kernel(state_term: Callable | None = None, output_term: Callable | None = None) -> Callable:
    """The rig-loop kernel of :func:`simulate_loops` calling compiled nonlinear terms.

    ``state_term(x, u, theta, out)`` and ``output_term(x, theta, out)`` are numba functions
    (:func:`compile_casadi`), ``None`` for an absent term. Without terms this is the module's kernel
    (cached on disk); with terms, a copy of it compiled (not cached on disk) on first call, one per pair of
    terms (``functools.cache`` on the pair: the same terms give the same kernel).
    """
    if state_term is None and output_term is None:
        return _rig_kernel
    return _rig_kernel_for(_no_state_term if state_term is None else state_term,
                           _no_output_term if output_term is None else output_term)


def _limit_vector(name: str, a: ArrayLike | None, m: int, default: float) -> np.ndarray:
    if a is None:
        return np.full(m, default)
    arr = np.asarray(a, dtype=float)
    if arr.shape != (m,) or np.any(np.isnan(arr)):
        raise DimensionError(f"{name} has shape {arr.shape}, expected ({m},): one number per input of the loop")
    return arr


def simulate_loops(stack: LoopStack, u_ff: ArrayLike, r: ArrayLike, *, ts: float,
                   u_min: ArrayLike | None = None, u_max: ArrayLike | None = None,
                   rate_max: ArrayLike | None = None, u_initial: ArrayLike | None = None,
                   noise: ArrayLike | None = None, theta: ArrayLike | None = None,
                   state_term: Callable | None = None, output_term: Callable | None = None) -> BatchSimulation:
    """Simulate stacked closed loops on a rig: target ``r``, feed-forward ``u_ff``, optional rig effects.

    The effects come as arrays and compiled functions; :meth:`studio.rig.Rig.simulate` translates a
    :class:`studio.rig.Rig` value into them (this module knows no rig type).

    Parameters
    ----------
    stack : LoopStack
        Closed loops from :func:`studio.loop.closed_loop` at S parameter points (:func:`stack_loops`).
    u_ff : array_like, shape (N, m) or (S, N, m)
    r : array_like, shape (N, p) or (S, N, p)
    ts : float
        Sampling time in s (used by the rate limit).
    u_min, u_max : array_like, shape (m,), optional
        Stroke limits of the total drive (``None``: unbounded on that side; +-inf allowed).
    rate_max : array_like, shape (m,), optional
        Largest drive velocity in drive units per second (``None``: no rate limit).
    u_initial : array_like, shape (m,), optional
        Drive before the first sample, from which the rate limit starts (zero by default).
    noise : array_like, shape (S, N, p), optional
        Measurement noise added to the outputs the controller sees.
    theta : array_like, shape (S, q), optional
        Parameter values of the nonlinear terms at each sample (needed with a term).
    state_term, output_term : numba functions, optional
        ``state_term(x, u, theta, out)`` (a state term; needs ``stack.Gamma``) and
        ``output_term(x, theta, out)``, as compiled by :func:`compile_casadi`.

    Returns
    -------
    BatchSimulation
    """
    S, m, p, n = stack.S, stack.m, stack.p, stack.n
    u_ff = _exogenous("u_ff", u_ff, S, m)
    r = _exogenous("r", r, S, p)
    N = u_ff.shape[1]
    if r.shape[1] != N:
        raise DimensionError(f"u_ff has {N} samples but r has {r.shape[1]}; give both the same length")
    if ts <= 0 or not np.isfinite(ts):
        raise ProblemError(f"ts must be a positive sampling time in s; got {ts}")
    w = np.concatenate([np.broadcast_to(u_ff, (max(u_ff.shape[0], r.shape[0]), N, m)),
                        np.broadcast_to(r, (max(u_ff.shape[0], r.shape[0]), N, p))], axis=2)
    r_out = r[0] if r.shape[0] == 1 else r
    limited_drive = u_min is not None or u_max is not None or rate_max is not None
    if not limited_drive and noise is None and state_term is None and output_term is None:
        out = simulate_lti(stack.A, stack.B, stack.C, stack.D, w)
        return BatchSimulation(y=out[:, :, :p], u=out[:, :, p:], r=r_out, y_measured=None,
                               limited=np.zeros(S, dtype=np.int64), ts=float(ts))
    if noise is not None:
        nz = np.asarray(noise, dtype=float)
        if nz.shape != (S, N, p):
            raise DimensionError(f"the noise has shape {nz.shape}, expected ({S}, {N}, {p}): (sample, time, output)")
    else:
        nz = np.zeros((1, 1, p))
    Duu = stack.D[:, p:, :m]
    try:
        Duu_inv = np.linalg.inv(Duu)
    except np.linalg.LinAlgError as exc:
        raise StructureError(
            "the closed loop's feed-through from u_ff to u_total is singular; the drive cannot be "
            "limited consistently (check the plant's D and the controller's Dk)"
        ) from exc
    umin = _limit_vector("u_min", u_min, m, -np.inf)
    umax = _limit_vector("u_max", u_max, m, np.inf)
    rate_step = np.zeros(0) if rate_max is None else _limit_vector("rate_max", rate_max, m, np.inf) * ts
    u_init = _limit_vector("u_initial", u_initial, m, 0.0)
    kernel = rig_kernel(state_term, output_term)
    has_f, has_g = state_term is not None, output_term is not None
    theta_arr = np.zeros((S, 0))
    E = np.zeros((S, n, 0))
    if has_f or has_g:
        theta_arr = _as_float("theta", theta if theta is not None else np.zeros((S, 0)))
        if theta_arr.ndim != 2 or theta_arr.shape[0] != S:
            raise DimensionError(
                f"theta has shape {theta_arr.shape}, expected ({S}, q): the nonlinear terms' parameters per sample"
            )
        if has_f:
            if stack.Gamma is None:
                raise ProblemError(
                    "a nonlinear state term needs LoopStack.Gamma (zoh_gamma of each continuous A); "
                    "build the loops with studio.verify.loops_at_points(..., with_gamma=True)"
                )
            E = stack.Gamma
    y = np.empty((S, N, p))
    u = np.empty((S, N, m))
    limited = np.zeros(S, dtype=np.int64)
    has_aw = stack.Baw is not None
    Baw = stack.Baw if has_aw else np.zeros((S, 0, 0))
    args = tuple(_own(a) for a in (stack.A, stack.B, stack.C, stack.D, Duu_inv, Baw))
    args += (has_aw, _own(w), _own(nz), noise is not None)
    args += tuple(_own(a) for a in (umin, umax, rate_step, u_init, theta_arr, E))
    args += (has_f, has_g, n, m, p, y, u, limited, _chunk_size(S, min(threads(), S)))
    _run_ranges(kernel, S, args)
    y_meas = y + nz if noise is not None else None
    return BatchSimulation(y=y, u=u, r=r_out, y_measured=y_meas, limited=limited, ts=float(ts))


# --------------------------------------------------------------------------------------------------
# statistics of a batch of runs
# --------------------------------------------------------------------------------------------------
@nb.njit(nogil=True, cache=True)
def _stats_kernel(y, r, u, ts, var_y, var_e, sum_e2, peak_e, sum_u2, u_max, u_min, sum_du2, peak_du, peak_y,
                  finite, s_begin, s_end):  # pragma: no cover - compiled
    """Per run ``s`` and channel: the variances of ``y`` and ``e = y - r`` (two passes: the mean, then the
    squared deviations, as ``np.var``), the sum of ``e**2``, the largest ``|e|`` and ``|y|``; per drive channel
    the sum of ``u**2``, its max and min, and of its difference quotient ``(u[k+1] - u[k]) / ts`` the sum of
    squares and the largest magnitude. ``finite[s]``: every sum finite (a NaN or inf anywhere propagates)."""
    N = y.shape[1]
    p = y.shape[2]
    m = u.shape[2]
    shared = r.shape[0] == 1
    my = np.empty(p)
    me = np.empty(p)
    for s in range(s_begin, s_end):
        rs = 0 if shared else s
        for c in range(p):
            my[c] = 0.0
            me[c] = 0.0
        for k in range(N):
            for c in range(p):
                yv = y[s, k, c]
                my[c] += yv
                me[c] += yv - r[rs, k, c]
        for c in range(p):
            my[c] /= N
            me[c] /= N
        ok = True
        for c in range(p):
            vy = 0.0
            ve = 0.0
            e2 = 0.0
            pe = 0.0
            py = 0.0
            for k in range(N):
                yv = y[s, k, c]
                ev = yv - r[rs, k, c]
                dy = yv - my[c]
                de = ev - me[c]
                vy += dy * dy
                ve += de * de
                e2 += ev * ev
                ae = abs(ev)
                if ae > pe:
                    pe = ae
                ay = abs(yv)
                if ay > py:
                    py = ay
            var_y[s, c] = vy / N
            var_e[s, c] = ve / N
            sum_e2[s, c] = e2
            peak_e[s, c] = pe
            peak_y[s, c] = py
            if not (np.isfinite(vy) and np.isfinite(ve) and np.isfinite(my[c]) and np.isfinite(me[c])):
                ok = False
        for j in range(m):
            u2 = 0.0
            hi = -np.inf
            lo = np.inf
            d2 = 0.0
            pd = 0.0
            for k in range(N):
                uv = u[s, k, j]
                u2 += uv * uv
                if uv > hi:
                    hi = uv
                if uv < lo:
                    lo = uv
                if k + 1 < N:
                    d = (u[s, k + 1, j] - uv) / ts
                    d2 += d * d
                    ad = abs(d)
                    if ad > pd:
                        pd = ad
            sum_u2[s, j] = u2
            u_max[s, j] = hi
            u_min[s, j] = lo
            sum_du2[s, j] = d2
            peak_du[s, j] = pd
            if not (np.isfinite(u2) and np.isfinite(d2)):
                ok = False
        finite[s] = ok


@dataclass(frozen=True)
class RunStatistics:
    """What a table of a batch of runs needs, from one pass over the records (:func:`run_statistics`).

    ``(S, p)`` per output: ``var_y``, ``var_e`` (population variances of ``y`` and ``e = y - r``), ``rms_error``,
    ``peak_error``, ``peak_y``; ``(S, m)`` per drive channel: ``drive_rms``, ``drive_peak``, ``drive_stroke``,
    ``drive_velocity_rms``, ``drive_velocity_peak`` (of ``diff(u) / ts``); ``finite`` (S,): no NaN or inf in
    the run (where False the other figures mean nothing)."""

    var_y: np.ndarray
    var_e: np.ndarray
    rms_error: np.ndarray
    peak_error: np.ndarray
    peak_y: np.ndarray
    drive_rms: np.ndarray
    drive_peak: np.ndarray
    drive_stroke: np.ndarray
    drive_velocity_rms: np.ndarray
    drive_velocity_peak: np.ndarray
    finite: np.ndarray


def run_statistics(y: ArrayLike, r: ArrayLike, u: ArrayLike, *, ts: float) -> RunStatistics:
    """Per-run statistics of a batch ``y`` (S, N, p) against a target ``r`` (N, p) shared by the batch or
    (S, N, p), with the drive ``u`` (S, N, m): :class:`RunStatistics`, read straight from the simulation's
    ``(sample, time, channel)`` layout in parallel threads (no copies of the batch; the figures of
    :func:`studio.comfort.tracking_metrics` to rounding, tests/test_verify.py)."""
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    r = np.asarray(r, dtype=float)
    r = r[None] if r.ndim == 2 else r
    if y.ndim != 3 or u.ndim != 3 or u.shape[:2] != y.shape[:2] or r.shape[1:] != y.shape[1:] \
            or r.shape[0] not in (1, y.shape[0]):
        raise DimensionError(f"y {y.shape}, r {r.shape}, u {u.shape}: expected y (S, N, p), r (N, p) or (S, N, p), "
                             f"u (S, N, m)")
    S, N, p = y.shape
    m = u.shape[2]
    if N < 2:
        raise DimensionError(f"the runs have {N} samples; statistics need at least 2")
    out_p = [np.empty((S, p)) for _ in range(5)]
    out_m = [np.empty((S, m)) for _ in range(5)]
    finite = np.zeros(S, dtype=np.bool_)
    var_y, var_e, sum_e2, peak_e, peak_y = out_p
    sum_u2, u_max, u_min, sum_du2, peak_du = out_m
    _run_ranges(_stats_kernel, S, (_own(y), _own(r), _own(u), float(ts), var_y, var_e, sum_e2, peak_e, sum_u2,
                                   u_max, u_min, sum_du2, peak_du, peak_y, finite))
    return RunStatistics(var_y=var_y, var_e=var_e, rms_error=np.sqrt(sum_e2 / N), peak_error=peak_e,
                         peak_y=peak_y, drive_rms=np.sqrt(sum_u2 / N), drive_peak=np.maximum(u_max, -u_min),
                         drive_stroke=u_max - u_min, drive_velocity_rms=np.sqrt(sum_du2 / (N - 1)),
                         drive_velocity_peak=peak_du, finite=finite)
