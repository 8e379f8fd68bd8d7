"""Batched closed-loop simulation over many parameter points at once (the verifier's inner loop).

Two paths share one data layout, signals ``(sample, time, channel)``:

* :func:`simulate_lti` -- many discrete LTI systems ``x[k+1] = A_s x[k] + B_s w[k]``,
  ``y[k] = C_s x[k] + D_s w[k]`` driven by one shared exogenous input ``(N, nw)`` or one per sample
  ``(S, N, nw)``. A numba kernel (``nogil``) runs ranges of samples in parallel threads; inside a chunk the
  samples are the innermost, contiguous axis ("batch-last"), so the compiler vectorises across samples.
* :func:`simulate_loops` -- closed loops built by :func:`studio.loop.closed_loop` (inputs
  ``w = [u_ff; r]``, outputs ``[y; u_total]``) with what a real rig adds: actuator stroke saturation and
  a velocity (rate) limit on the total drive, seeded measurement noise on the outputs the controller
  sees, and optional nonlinear plant terms (e.g. a progressive spring) given as CasADi expressions and
  compiled to numba.

The nonlinear path never rebuilds the plant/controller interconnection. It works on the closed-loop
matrices from :func:`studio.loop.closed_loop` and expresses each rig effect as an exact correction of the
closed loop's exogenous input:

* saturation: the applied drive ``u = sat(v)`` of the commanded total ``v`` is obtained by adding
  ``delta = D_uu^{-1} (sat(v) - v)`` to the feed-forward input (``D_uu`` is the closed loop's
  ``u_ff -> u_total`` feed-through, the identity for a strictly proper plant);
* measurement noise ``n`` and a nonlinear output term ``g(x)``: the controller sees
  ``e_y = y + g + n - r``, i.e. the loop is driven by ``r_eff = r - g - n``;
* a nonlinear state term ``f_c(x, u)`` of the continuous plant ``dx/dt = A_c x + B_c u + f_c``: held
  constant over a sample like an input (ZOH), it adds ``Gamma f_c(x[k], u[k])`` with
  ``Gamma = int_0^Ts exp(A_c t) dt`` (:func:`zoh_gamma`) to the plant states (the first ``n`` closed-loop
  states).

See methods.md §3.3 (the verifier simulates the same augmented matrices the certificate uses) and §6.
"""

from __future__ import annotations

import math
import os
import types
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from studio.discretize import readonly
from studio.errors import DimensionError, ProblemError, StructureError

try:  # numba is a declared dependency; the import guard only gives a clear message if it is missing
    import numba as nb
except ImportError as exc:  # pragma: no cover - exercised only on a broken install
    raise ImportError(
        "studio.batch needs numba (a dependency of studio); install it with `pip install numba`"
    ) from exc

__all__ = [
    "ActuatorLimits",
    "MeasurementNoise",
    "NonlinearTerms",
    "LoopStack",
    "BatchSimulation",
    "simulate_lti",
    "simulate_loops",
    "stack_loops",
    "zoh_gamma",
    "compile_casadi",
    "box_points",
    "plants_at_points",
    "loops_at_points",
    "BOX_KINDS",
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


def simulate_lti(A, B, C, D, w, *, x0=None):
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


# --------------------------------------------------------------------------------------------------
# rig effects
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActuatorLimits:
    """Stroke and velocity limits of the actuator, applied to the total drive ``u_ff + u_fb``.

    Parameters
    ----------
    u_min, u_max : array_like, shape (m,)
        Stroke limits in drive units (e.g. m for a displacement-controlled actuator); use +-inf for none.
    rate_max : array_like, shape (m,), optional
        Largest drive velocity in drive units per second; ``None`` for no rate limit.
    u_initial : array_like, shape (m,), optional
        Drive before the first sample (the rig at rest: zero), from which the rate limit starts.
    """

    u_min: np.ndarray
    u_max: np.ndarray
    rate_max: np.ndarray | None = None
    u_initial: np.ndarray | None = None

    def __post_init__(self):
        lo = np.atleast_1d(np.asarray(self.u_min, dtype=float))
        hi = np.atleast_1d(np.asarray(self.u_max, dtype=float))
        if lo.shape != hi.shape or lo.ndim != 1:
            raise DimensionError(
                f"u_min and u_max must both have shape (m,); got {lo.shape} and {hi.shape}"
            )
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo >= hi):
            raise ProblemError(
                f"actuator limits need u_min < u_max per input; got u_min={lo}, u_max={hi}"
            )
        object.__setattr__(self, "u_min", readonly(lo))
        object.__setattr__(self, "u_max", readonly(hi))
        if self.rate_max is not None:
            rate = np.broadcast_to(np.asarray(self.rate_max, dtype=float), lo.shape)
            if np.any(~(rate > 0)):
                raise ProblemError(
                    f"rate_max must be positive per input (drive units per second); got {rate}"
                )
            object.__setattr__(self, "rate_max", readonly(rate))
        u_init = np.zeros_like(lo) if self.u_initial is None else np.broadcast_to(
            np.asarray(self.u_initial, dtype=float), lo.shape)
        if np.any(u_init < lo) or np.any(u_init > hi):
            raise ProblemError(
                f"u_initial {u_init} lies outside the stroke limits [{lo}, {hi}]; start inside them"
            )
        object.__setattr__(self, "u_initial", readonly(u_init))

    @property
    def m(self):
        return self.u_min.shape[0]


@dataclass(frozen=True)
class MeasurementNoise:
    """White Gaussian noise added to the outputs the controller sees.

    Sample ``s`` draws its noise from ``numpy.random.default_rng([seed, s])``, so a sample's noise does
    not depend on how many other samples are simulated or how they are chunked.

    Parameters
    ----------
    std : array_like, shape (p,)
        Standard deviation per output, in output units.
    seed : int
    """

    std: np.ndarray
    seed: int = 0

    def __post_init__(self):
        std = np.atleast_1d(np.asarray(self.std, dtype=float))
        if std.ndim != 1 or np.any(~(std >= 0)):
            raise ProblemError(f"noise std must be a non-negative vector, one per output; got {std}")
        object.__setattr__(self, "std", readonly(std))

    def draw(self, S, N, *, first_sample=0):
        """Noise of samples ``first_sample .. first_sample+S-1``, shape (S, N, p)."""
        p = self.std.shape[0]
        out = np.empty((S, N, p))
        for s in range(S):
            rng = np.random.default_rng([int(self.seed), first_sample + s])
            out[s] = rng.standard_normal((N, p)) * self.std
        return out


# --------------------------------------------------------------------------------------------------
# CasADi -> numba
# --------------------------------------------------------------------------------------------------
def _op_table():
    import casadi as ca

    binary = {
        "OP_ADD": "({a} + {b})", "OP_SUB": "({a} - {b})", "OP_MUL": "({a} * {b})",
        "OP_DIV": "({a} / {b})", "OP_POW": "({a} ** {b})", "OP_CONSTPOW": "({a} ** {b})",
        "OP_FMIN": "min({a}, {b})", "OP_FMAX": "max({a}, {b})", "OP_ATAN2": "math.atan2({a}, {b})",
        "OP_HYPOT": "math.hypot({a}, {b})", "OP_FMOD": "math.fmod({a}, {b})",
        "OP_COPYSIGN": "math.copysign({a}, {b})",
        "OP_LT": "(1.0 if {a} < {b} else 0.0)", "OP_LE": "(1.0 if {a} <= {b} else 0.0)",
        "OP_EQ": "(1.0 if {a} == {b} else 0.0)", "OP_NE": "(1.0 if {a} != {b} else 0.0)",
        "OP_AND": "(1.0 if ({a} != 0.0 and {b} != 0.0) else 0.0)",
        "OP_OR": "(1.0 if ({a} != 0.0 or {b} != 0.0) else 0.0)",
        "OP_IF_ELSE_ZERO": "({b} if {a} != 0.0 else 0.0)",
    }
    unary = {
        "OP_ASSIGN": "{a}", "OP_NEG": "(-{a})", "OP_SQ": "({a} * {a})", "OP_TWICE": "(2.0 * {a})",
        "OP_INV": "(1.0 / {a})", "OP_SQRT": "math.sqrt({a})", "OP_EXP": "math.exp({a})",
        "OP_LOG": "math.log({a})", "OP_SIN": "math.sin({a})", "OP_COS": "math.cos({a})",
        "OP_TAN": "math.tan({a})", "OP_ASIN": "math.asin({a})", "OP_ACOS": "math.acos({a})",
        "OP_ATAN": "math.atan({a})", "OP_SINH": "math.sinh({a})", "OP_COSH": "math.cosh({a})",
        "OP_TANH": "math.tanh({a})", "OP_ASINH": "math.asinh({a})", "OP_ACOSH": "math.acosh({a})",
        "OP_ATANH": "math.atanh({a})", "OP_FABS": "abs({a})", "OP_FLOOR": "math.floor({a})",
        "OP_CEIL": "math.ceil({a})", "OP_ERF": "math.erf({a})", "OP_EXPM1": "math.expm1({a})",
        "OP_LOG1P": "math.log1p({a})",
        "OP_SIGN": "(1.0 if {a} > 0.0 else (-1.0 if {a} < 0.0 else 0.0))",
        "OP_NOT": "(1.0 if {a} == 0.0 else 0.0)",
    }
    table = {}
    for name, fmt in binary.items():
        if hasattr(ca, name):
            table[getattr(ca, name)] = (2, fmt)
    for name, fmt in unary.items():
        if hasattr(ca, name):
            table[getattr(ca, name)] = (1, fmt)
    return table, ca


def compile_casadi(fun, *, name="f"):
    """Translate a scalar-expression (SX) ``casadi.Function`` into a numba function.

    The result has the signature ``g(in_0, ..., in_{k-1}, out)`` with 1-D float arrays: each input
    holds the dense entries of the CasADi input (column-major), ``out`` receives the dense entries of
    the single output. Supported: arithmetic, powers, elementary functions, min/max, comparisons and
    ``if_else``; anything else raises :class:`ProblemError`.
    """
    table, ca = _op_table()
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
    nin = fun.n_in()
    sp_in = [fun.sparsity_in(i) for i in range(nin)]
    sp_out = fun.sparsity_out(0)
    dense_rows_in = []
    for sp in sp_in:  # map nonzero index -> dense (column-major) index
        rows = sp.row()
        cols = sp.get_col()
        dense_rows_in.append([r + c * sp.size1() for r, c in zip(rows, cols)])
    out_rows = [r + c * sp_out.size1() for r, c in zip(sp_out.row(), sp_out.get_col())]
    args = [f"in{i}" for i in range(nin)]
    lines = [f"def {name}({', '.join(args)}, out):"]
    lines.append(f"    for _i in range({sp_out.numel()}):")
    lines.append("        out[_i] = 0.0")
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        ins = fun.instruction_input(k)
        outs = fun.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"    w{outs[0]} = in{ins[0]}[{dense_rows_in[ins[0]][ins[1]]}]")
        elif op == ca.OP_OUTPUT:
            lines.append(f"    out[{out_rows[outs[1]]}] = w{ins[0]}")
        elif op == ca.OP_CONST:
            c = float(fun.instruction_constant(k))
            lit = repr(c) if math.isfinite(c) else ("math.nan" if math.isnan(c) else
                                                    ("math.inf" if c > 0 else "-math.inf"))
            lines.append(f"    w{outs[0]} = {lit}")
        elif op in table:
            arity, fmt = table[op]
            a = f"w{ins[0]}"
            b = f"w{ins[1]}" if arity == 2 else ""
            lines.append(f"    w{outs[0]} = {fmt.format(a=a, b=b)}")
        else:
            raise ProblemError(
                f"the nonlinear term {fun.name()} uses the CasADi operation with id {op}, which the "
                f"simulator cannot compile; write it with arithmetic, powers, exp/log, trigonometric "
                f"functions, fabs, fmin/fmax, comparisons or if_else"
            )
    src = "\n".join(lines)
    namespace = {"math": math}
    exec(compile(src, f"<studio nonlinear term {name}>", "exec"), namespace)  # noqa: S102 - generated
    return nb.njit(cache=False)(namespace[name])


@nb.njit(cache=True)
def _no_state_term(x, u, theta, out):  # pragma: no cover - compiled
    return


@nb.njit(cache=True)
def _no_output_term(x, theta, out):  # pragma: no cover - compiled
    return


@dataclass(frozen=True)
class NonlinearTerms:
    """Nonlinear additions to the continuous-time plant, as CasADi functions.

    ``dx/dt = A_c x + B_c u + f(x, u, theta)`` and ``y = C x + g(x, theta)``; ``theta`` holds the values
    of ``param_names`` (the plant's physical parameters and any extra ones such as a cubic spring rate).

    Parameters
    ----------
    param_names : tuple of str
    state : casadi.Function, optional
        ``f(x (n,), u (m,), theta (q,)) -> (n,)``, e.g. a progressive spring
        ``[0, 0, -k3 (x_c - x_w)^3 / m_c, k3 (x_c - x_w)^3 / m_w]``.
    output : casadi.Function, optional
        ``g(x (n,), theta (q,)) -> (p,)``: the same term as seen by the sensors (an accelerometer on
        the body sees ``-k3 (x_c - x_w)^3 / m_c``).
    """

    param_names: tuple
    state: object = None
    output: object = None
    _compiled: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "param_names", tuple(self.param_names))
        if self.state is not None and self.state.n_in() != 3:
            raise ProblemError("the nonlinear state term must be a function f(x, u, theta)")
        if self.output is not None and self.output.n_in() != 2:
            raise ProblemError("the nonlinear output term must be a function g(x, theta)")

    @classmethod
    def from_expressions(cls, *, state_names, input_names, output_names, param_names,
                         state_terms=None, output_terms=None, parse=None):
        """Build from expressions written in the problem file.

        ``state_terms`` maps a state name to an expression (its additive time derivative, in state
        units per second) and ``output_terms`` maps an output name to an additive expression. Entries
        may be CasADi SX expressions in symbols named like the states, inputs and parameters, or
        strings parsed by ``parse(text, symbols) -> SX`` (the problem-file expression parser).
        """
        import casadi as ca

        names = list(state_names) + list(input_names) + list(param_names)
        if len(set(names)) != len(names):
            raise ProblemError(f"state, input and parameter names must be distinct; got {names}")
        symbols = {nm: ca.SX.sym(nm) for nm in names}
        x = ca.vertcat(*[symbols[nm] for nm in state_names])
        u = ca.vertcat(*[symbols[nm] for nm in input_names])
        th = ca.vertcat(*[symbols[nm] for nm in param_names]) if param_names else ca.SX(0, 1)

        def expr_of(where, key, e):
            if isinstance(e, str):
                if parse is None:
                    raise ProblemError(f"{where} '{key}': a string expression needs a parser")
                return parse(e, symbols)
            if isinstance(e, (int, float)):
                return ca.SX(float(e))
            return e

        def substitute(e):
            # expressions built on other symbols of the same names are mapped onto ours
            free = ca.symvar(e)
            if not free:
                return e
            olds, news = [], []
            for v in free:
                nm = v.name()
                if nm not in symbols:
                    raise ProblemError(
                        f"the nonlinear term uses the unknown name '{nm}'; allowed: "
                        f"{sorted(symbols)}"
                    )
                olds.append(v)
                news.append(symbols[nm])
            return ca.substitute([e], olds, news)[0]

        state = output = None
        if state_terms:
            f = [ca.SX(0.0)] * len(state_names)
            for key, e in state_terms.items():
                if key not in state_names:
                    raise ProblemError(
                        f"nonlinear state term for unknown state '{key}'; states: {list(state_names)}"
                    )
                f[list(state_names).index(key)] = substitute(expr_of("state term", key, e))
            state = ca.Function("f_nl", [x, u, th], [ca.densify(ca.vertcat(*f))],
                                ["x", "u", "theta"], ["dx"])
        if output_terms:
            g = [ca.SX(0.0)] * len(output_names)
            for key, e in output_terms.items():
                if key not in output_names:
                    raise ProblemError(
                        f"nonlinear output term for unknown output '{key}'; outputs: "
                        f"{list(output_names)}"
                    )
                gi = substitute(expr_of("output term", key, e))
                if ca.depends_on(gi, u):
                    raise ProblemError(
                        f"the nonlinear output term for '{key}' depends on an input; output terms "
                        f"may depend on states and parameters only (no algebraic loop)"
                    )
                g[list(output_names).index(key)] = gi
            output = ca.Function("g_nl", [x, th], [ca.densify(ca.vertcat(*g))],
                                 ["x", "theta"], ["y"])
        return cls(param_names=tuple(param_names), state=state, output=output)

    def numba_functions(self):
        """(state_fun, output_fun) compiled with numba (no-op functions for absent terms)."""
        if "fns" not in self._compiled:
            fs = compile_casadi(self.state, name="f_nl") if self.state is not None else _no_state_term
            gs = compile_casadi(self.output, name="g_nl") if self.output is not None else _no_output_term
            self._compiled["fns"] = (fs, gs)
        return self._compiled["fns"]

    def kernel(self):
        """The rig-loop kernel calling these terms (compiled on first use, then kept)."""
        if "kernel" not in self._compiled:
            self._compiled["kernel"] = _rig_kernel_for(*self.numba_functions())
        return self._compiled["kernel"]

    def theta(self, params: Mapping[str, float]):
        missing = [n for n in self.param_names if n not in params]
        if missing:
            raise ProblemError(f"nonlinear terms need parameters {missing}; given {sorted(params)}")
        return np.array([float(params[n]) for n in self.param_names])


def zoh_gamma(Ac, ts):
    """``Gamma = int_0^Ts exp(A_c t) dt``, the ZOH input matrix of a term held over one sample.

    Computed exactly as the top-right block of ``expm([[A_c, I], [0, 0]] Ts)``.
    """
    Ac = _as_float("Ac", Ac)
    n = Ac.shape[0]
    if Ac.shape != (n, n):
        raise DimensionError(f"Ac has shape {Ac.shape}, expected a square matrix")
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = Ac
    M[:n, n:] = np.eye(n)
    return scipy.linalg.expm(M * ts)[:n, n:]


# --------------------------------------------------------------------------------------------------
# closed loops
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoopStack:
    """Closed loops of one controller structure at S parameter points, stacked on axis 0.

    Matrices as returned by :func:`studio.loop.closed_loop`: inputs ``w = [u_ff (m); r (p)]``, outputs
    ``[y (p); u_total (m)]``, states ``[plant (n); controller (nc)]``.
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
        object.__setattr__(self, "params", tuple(dict(p) for p in self.params))

    @property
    def S(self):
        return self.A.shape[0]

    @property
    def nx(self):
        return self.A.shape[1]


def stack_loops(loops: Sequence, *, params=(), Gamma=None):
    """Stack closed loops from :func:`studio.loop.closed_loop` (one per parameter point).

    Every loop must have the same sizes ``n, nc, m, p``. Only the outputs ``[y; u]`` (the first
    ``p + m`` rows of ``C`` and ``D``) are kept; ``e_y = y - r`` is recomputed from them.

    Parameters
    ----------
    loops : sequence of ClosedLoop
    params : sequence of mappings, optional
        The parameter values of each loop (kept for tables).
    Gamma : sequence of (n, n) arrays, optional
        :func:`zoh_gamma` of each point's continuous A (needed for nonlinear state terms).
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
    return LoopStack(A=A, B=B, C=C, D=D, n=n, m=m, p=p, params=tuple(params),
                     Gamma=None if Gamma is None else np.stack([np.asarray(g, float) for g in Gamma]))


BOX_KINDS = ("vertices", "grid", "random")


def box_points(box: Mapping[str, Sequence[float]], nominal: Mapping[str, float], *, kind: str,
               n: int | None = None, seed: int = 0) -> list:
    """Parameter points of a box: its vertices, a grid, or uniform random samples.

    Parameters
    ----------
    box : mapping name -> (lo, hi)
        The uncertain parameters (problem ``[parameters.box]``); the others stay at ``nominal``.
    nominal : mapping name -> value
        All parameters (the model values).
    kind : {"vertices", "grid", "random"}
        ``vertices``: the 2^d corners; ``grid``: ``n`` evenly spaced values per parameter (n^d points,
        corners included); ``random``: ``n`` points uniform in the box from ``default_rng(seed)``.

    Returns
    -------
    list of dict, each a full parameter set.
    """
    if kind not in BOX_KINDS:
        raise ProblemError(f"unknown point kind {kind!r}; choose one of {list(BOX_KINDS)}")
    names = [k for k, (lo, hi) in box.items() if hi > lo]
    lo = np.array([float(box[k][0]) for k in names])
    hi = np.array([float(box[k][1]) for k in names])
    if kind == "vertices":
        grid = [np.array([a, b]) for a, b in zip(lo, hi)]
    elif kind == "grid":
        if n is None or int(n) < 2:
            raise ProblemError(f"a grid needs n >= 2 values per parameter; got n = {n}")
        grid = [np.linspace(a, b, int(n)) for a, b in zip(lo, hi)]
    else:
        if n is None or int(n) < 1:
            raise ProblemError(f"random points need n >= 1; got n = {n}")
        u = np.random.default_rng(seed).uniform(size=(int(n), len(names)))
        vals = lo + u * (hi - lo)
        return [dict(nominal, **{k: float(v) for k, v in zip(names, row)}) for row in vals]
    if not names:
        return [dict(nominal)]
    mesh = np.meshgrid(*grid, indexing="ij")
    rows = np.stack([m.ravel() for m in mesh], axis=1)
    return [dict(nominal, **{k: float(v) for k, v in zip(names, row)}) for row in rows]


def plants_at_points(symbolic_plant, points: Sequence[Mapping[str, float]], *, ts) -> list:
    """The plant sampled (exact ZOH, :func:`studio.discretize.discretize`) at each point."""
    from studio.discretize import discretize

    return [discretize(symbolic_plant, pt, ts) for pt in points]


def loops_at_points(symbolic_plant, points: Sequence[Mapping[str, float]], controller, *, ts,
                    with_gamma: bool = False, plants=None) -> LoopStack:
    """Closed loops of one controller at many parameter points, stacked.

    Each point's plant is sampled with :func:`studio.discretize.discretize` (exact ZOH; or taken from
    ``plants``, :func:`plants_at_points`) and closed with :func:`studio.loop.closed_loop`, the one
    interconnection of the package; ``controller=None`` gives the open loop (feed-forward only).
    """
    from studio.loop import closed_loop

    plants = plants if plants is not None else plants_at_points(symbolic_plant, points, ts=ts)
    if len(plants) != len(points):
        raise DimensionError(f"{len(plants)} plants given for {len(points)} points; give one per point")
    loops, gammas = [], []
    for pt, d in zip(points, plants):
        loops.append(closed_loop(d.A, d.B, d.C, controller))
        if with_gamma:
            gammas.append(zoh_gamma(symbolic_plant.matrices(pt)[0], ts))
    return stack_loops(loops, params=[dict(p) for p in points], Gamma=gammas if with_gamma else None)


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
    def e(self):
        """Tracking error ``y - r`` of the true outputs, (S, N, p)."""
        return self.y - (self.r if self.r.ndim == 3 else self.r[None])


def _rig_kernel_py(A, B, C, D, Duu_inv, w, noise, has_noise, umin, umax, rate_step, u_init, theta, E,
                   has_f, has_g, n, m, p, y, u_out, limited, chunk, s_begin,
                   s_end):  # pragma: no cover - compiled
    """The rig loop for samples ``s_begin .. s_end-1``; see :func:`simulate_loops` for the algebra.

    Chunks of samples run side by side with the sample as the innermost, contiguous axis
    ("batch-last"), as in :func:`_lti_kernel`. One function on purpose: numba reference-counts every
    array argument of a call, so helper calls inside the time loop would cost more than the arithmetic.
    The nonlinear terms are the globals ``_output_term`` and ``_state_term``: the module's kernel
    :data:`_rig_kernel` sees the no-op functions and is cached on disk; :func:`_rig_kernel_for` compiles
    a copy whose globals are a set of compiled terms (once per set and process). The drive correction ``delta`` is computed at every step; where no limit acts it is
    exactly zero, so unlimited samples follow the linear recursion bit for bit.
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


def simulate_loops(stack: LoopStack, u_ff, r, *, ts, limits: ActuatorLimits | None = None,
                   noise: MeasurementNoise | None = None, nonlinear: NonlinearTerms | None = None,
                   theta=None):
    """Simulate stacked closed loops on a rig: target ``r``, feed-forward ``u_ff``, optional rig effects.

    Parameters
    ----------
    stack : LoopStack
        Closed loops from :func:`studio.loop.closed_loop` at S parameter points (:func:`stack_loops`).
    u_ff : array_like, shape (N, m) or (S, N, m)
    r : array_like, shape (N, p) or (S, N, p)
    ts : float
        Sampling time in s (used by the rate limit).
    limits : ActuatorLimits, optional
    noise : MeasurementNoise, optional
    nonlinear : NonlinearTerms, optional
        Needs ``stack.Gamma`` (:func:`zoh_gamma` of each sample's continuous A) for a state term, and
        ``theta`` (S, q): the values of ``nonlinear.param_names`` at each sample.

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
    if limits is None and noise is None and nonlinear is None:
        out = simulate_lti(stack.A, stack.B, stack.C, stack.D, w)
        return BatchSimulation(y=out[:, :, :p], u=out[:, :, p:], r=r_out, y_measured=None,
                               limited=np.zeros(S, dtype=np.int64), ts=float(ts))
    if limits is not None and limits.m != m:
        raise DimensionError(f"actuator limits are given for {limits.m} inputs, the loop has {m}")
    if noise is not None and noise.std.shape[0] != p:
        raise DimensionError(f"noise std is given for {noise.std.shape[0]} outputs, the loop has {p}")
    Duu = stack.D[:, p:, :m]
    try:
        Duu_inv = np.linalg.inv(Duu)
    except np.linalg.LinAlgError as exc:
        raise StructureError(
            "the closed loop's feed-through from u_ff to u_total is singular; the drive cannot be "
            "limited consistently (check the plant's D and the controller's Dk)"
        ) from exc
    if limits is None:
        umin = np.full(m, -np.inf)
        umax = np.full(m, np.inf)
        rate_step = np.zeros(0)
        u_init = np.zeros(m)
    else:
        umin, umax = np.array(limits.u_min), np.array(limits.u_max)
        rate_step = np.zeros(0) if limits.rate_max is None else np.array(limits.rate_max) * ts
        u_init = np.array(limits.u_initial)
    if noise is not None:
        nz = noise.draw(S, N)
    else:
        nz = np.zeros((1, 1, p))
    kernel = _rig_kernel
    has_f = has_g = False
    theta_arr = np.zeros((S, 0))
    E = np.zeros((S, n, 0))
    if nonlinear is not None:
        kernel = nonlinear.kernel()
        has_f, has_g = nonlinear.state is not None, nonlinear.output is not None
        q = len(nonlinear.param_names)
        theta_arr = _as_float("theta", theta if theta is not None else np.zeros((S, 0)))
        if theta_arr.shape != (S, q):
            raise DimensionError(
                f"theta has shape {theta_arr.shape}, expected ({S}, {q}): values of "
                f"{nonlinear.param_names} per sample"
            )
        if has_f:
            if stack.Gamma is None:
                raise ProblemError(
                    "a nonlinear state term needs LoopStack.Gamma (zoh_gamma of each continuous A); "
                    "build the loops with loops_at_points(..., with_gamma=True)"
                )
            E = stack.Gamma
    y = np.empty((S, N, p))
    u = np.empty((S, N, m))
    limited = np.zeros(S, dtype=np.int64)
    args = tuple(_own(a) for a in (stack.A, stack.B, stack.C, stack.D, Duu_inv, w, nz))
    args += (noise is not None,)
    args += tuple(_own(a) for a in (umin, umax, rate_step, u_init, theta_arr, E))
    args += (has_f, has_g, n, m, p, y, u, limited, _chunk_size(S, min(threads(), S)))
    _run_ranges(kernel, S, args)
    y_meas = y + nz if noise is not None else None
    return BatchSimulation(y=y, u=u, r=r_out, y_measured=y_meas, limited=limited, ts=float(ts))


# --------------------------------------------------------------------------------------------------
# verification over the parameter box
# --------------------------------------------------------------------------------------------------
#: keys of the problem file's [verify] section (all optional) and what they mean
VERIFY_KEYS = {
    "points": "which points of the box: a list of 'vertices', 'grid', 'random' (default ['vertices', 'random'])",
    "samples": "number of random points (default 200)",
    "grid": "values per parameter of the grid (default 3)",
    "seed": "seed of the random points and of the measurement noise (default 0)",
    "band": "evaluation band [lo, hi] in Hz (default [0.5, 50], cut at 0.8 x Nyquist)",
    "noise": "measurement noise std per output, in output units (default none)",
    "u_min": "stroke limit per input, lower (default none)",
    "u_max": "stroke limit per input, upper (default none)",
    "rate_max": "drive velocity limit per input, units/s (default none)",
    "nonlinear": "table {state = {state = 'expr'}, output = {output = 'expr'}, parameters = {name = value}}: "
                 "additive nonlinear plant terms (continuous time) in the state, input and parameter names",
}


@dataclass(frozen=True)
class VerifySettings:
    """What the box verification simulates (parsed from the problem's ``[verify]`` section)."""

    points: tuple = ("vertices", "random")
    samples: int = 200
    grid: int = 3
    seed: int = 0
    band: tuple | None = None
    noise: tuple | None = None
    u_min: tuple | None = None
    u_max: tuple | None = None
    rate_max: tuple | None = None
    nonlinear: Mapping | None = None

    @classmethod
    def from_spec(cls, spec) -> VerifySettings:
        """From a problem's :class:`studio.problem.VerifySpec`."""
        nl = None
        if spec.nonlinear is not None:
            nl = {"state": dict(spec.nonlinear.state), "output": dict(spec.nonlinear.output),
                  "parameters": dict(spec.nonlinear.parameters)}
        return cls(points=spec.points, samples=spec.samples, grid=spec.grid, seed=spec.seed, band=spec.band,
                   noise=spec.noise, u_min=spec.u_min, u_max=spec.u_max, rate_max=spec.rate_max, nonlinear=nl)

    def limits(self, m):
        if self.u_min is None and self.u_max is None and self.rate_max is None:
            return None
        lo = np.full(m, -np.inf) if self.u_min is None else np.array(self.u_min)
        hi = np.full(m, np.inf) if self.u_max is None else np.array(self.u_max)
        return ActuatorLimits(u_min=lo, u_max=hi, rate_max=None if self.rate_max is None else np.array(self.rate_max))

    def as_dict(self):
        out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}
        if self.nonlinear is not None:
            out["nonlinear"] = {k: dict(v) for k, v in self.nonlinear.items()}
        return out


@dataclass(frozen=True)
class BoxVerification:
    """The verifier's view of every controller at every point of the box.

    points : the parameter sets; labels : "model", "system", "vertex", "grid" or "random" per point
    metrics : kind -> :class:`studio.comfort.TrackingMetrics` over the points (leading axis S)
    spectral_radius, limited : kind -> (S,) arrays; output_names; settings : VerifySettings
    """

    points: tuple
    labels: tuple
    metrics: Mapping
    spectral_radius: Mapping
    limited: Mapping
    output_names: tuple
    settings: VerifySettings
    steps: int

    def worst(self, kind) -> dict:
        """Worst case over the box for one controller: per output the lowest VAF (and where), the
        largest RMS / peak / band error; the largest drive peak, stroke and velocity; the largest
        closed-loop spectral radius."""
        mt = self.metrics[kind]
        i_vaf = np.argmin(mt.vaf, axis=0)
        i_rho = int(np.argmax(self.spectral_radius[kind]))
        return {
            "vaf": [float(mt.vaf[i, j]) for j, i in enumerate(i_vaf)],
            "vaf_point": [dict(self.points[i]) for i in i_vaf],
            "vaf_point_label": [self.labels[i] for i in i_vaf],
            "rms_error": np.max(mt.rms_error, axis=0).tolist(),
            "peak_error": np.max(mt.peak_error, axis=0).tolist(),
            "relative_rms_error": np.max(mt.relative_rms_error, axis=0).tolist(),
            "band_rms_error": np.max(mt.band_rms_error, axis=0).tolist(),
            "psd_error_db": np.max(mt.psd_error_db, axis=0).tolist(),
            "drive_peak": np.max(mt.drive_peak, axis=0).tolist(),
            "drive_stroke": np.max(mt.drive_stroke, axis=0).tolist(),
            "drive_velocity_peak": np.max(mt.drive_velocity_peak, axis=0).tolist(),
            "spectral_radius": float(self.spectral_radius[kind][i_rho]),
            "spectral_radius_point": dict(self.points[i_rho]),
            "points_limited": int(np.count_nonzero(self.limited[kind])),
        }

    def distribution(self, kind, q=(0, 5, 50, 95, 100)) -> dict:
        """Percentiles over the points of VAF and relative RMS error per output, and of the spectral radius."""
        mt = self.metrics[kind]
        return {
            "percentiles": list(q),
            "vaf": np.percentile(mt.vaf, q, axis=0, method="nearest").T.tolist(),
            "relative_rms_error": np.percentile(mt.relative_rms_error, q, axis=0, method="nearest").T.tolist(),
            "spectral_radius": np.percentile(self.spectral_radius[kind], q, method="nearest").tolist(),
        }

    def as_dict(self) -> dict:
        return {
            "points": len(self.points),
            "labels": {lab: self.labels.count(lab) for lab in sorted(set(self.labels))},
            "steps": self.steps,
            "outputs": list(self.output_names),
            "settings": self.settings.as_dict(),
            "worst": {k: self.worst(k) for k in self.metrics},
            "distribution": {k: self.distribution(k) for k in self.metrics},
        }


def _nonlinear_from_settings(settings, sp):
    from studio.plant import parse_expression

    nl = settings.nonlinear
    extra = {k: float(v) for k, v in dict(nl.get("parameters", {})).items()}
    names = list(sp.param_names) + [k for k in extra if k not in sp.param_names]
    terms = NonlinearTerms.from_expressions(
        state_names=sp.state_names, input_names=sp.input_names, output_names=sp.output_names,
        param_names=names, state_terms=dict(nl.get("state", {})) or None,
        output_terms=dict(nl.get("output", {})) or None,
        parse=lambda text, symbols: parse_expression(text, symbols, where="[verify.nonlinear]"),
    )
    return terms, extra


def _metrics_where_finite(y, r, u, ts, *, band, wk_channels):
    """Metrics of the samples whose run stayed finite; a diverged run (an unstable loop at that point)
    gets VAF -inf and error/drive metrics +inf, so it is the worst case wherever it occurs."""
    from studio.comfort import TrackingMetrics, tracking_metrics

    ok = np.isfinite(y).all(axis=(1, 2)) & np.isfinite(u).all(axis=(1, 2)) & (np.abs(y).max(axis=(1, 2)) < 1e100)
    if ok.all():
        return tracking_metrics(y, r, u, ts, band=band, wk_channels=wk_channels)
    S = y.shape[0]
    if ok.any():
        good = tracking_metrics(y[ok], r, u[ok], ts, band=band, wk_channels=wk_channels)
    else:
        good = tracking_metrics(np.zeros((1,) + y.shape[1:]) + r, r, np.zeros((1,) + u.shape[1:]), ts, band=band,
                                wk_channels=wk_channels)
    fields = {}
    for name, val in good.__dict__.items():
        if name == "band":
            continue
        full = np.full((S,) + val.shape[1:], -np.inf if name == "vaf" else np.inf)
        if name in ("wk_rms_target",):
            full[:] = val[0]
        full[ok] = val if ok.any() else full[ok]
        fields[name] = full
    return TrackingMetrics(band=good.band, **fields)


def verify_over_box(symbolic_plant, controllers: Mapping, u_ff, r, *, ts, box, model_params, system_params,
                    settings: VerifySettings | None = None, wk_channels=()) -> BoxVerification:
    """Simulate every controller (``None`` = feed-forward only) at the model point, the system point
    and the requested points of the box, with the rig effects of ``settings``, and compute the
    tracking, comfort and drive metrics at every point (:func:`studio.comfort.tracking_metrics`).

    The loops are built by :func:`loops_at_points` (exact ZOH + :func:`studio.loop.closed_loop`).
    """
    settings = settings or VerifySettings()
    points = [dict(model_params), dict(system_params)]
    labels = ["model", "system"]
    for kind in settings.points:
        pts = box_points(box, model_params, kind=kind, n=settings.samples if kind == "random" else settings.grid,
                         seed=settings.seed)
        points += pts
        labels += ["vertex" if kind == "vertices" else kind] * len(pts)
    nonlinear, extra = (None, {})
    if settings.nonlinear is not None:
        nonlinear, extra = _nonlinear_from_settings(settings, symbolic_plant)
    u_ff = np.asarray(u_ff, dtype=float)
    r = np.asarray(r, dtype=float)
    noise = None if settings.noise is None else MeasurementNoise(std=settings.noise, seed=settings.seed)
    limits = settings.limits(u_ff.shape[1])
    metrics, rho, limited = {}, {}, {}
    theta = None
    if nonlinear is not None:
        theta = np.array([[dict(pt, **extra)[nm] for nm in nonlinear.param_names] for pt in points])
    plants = plants_at_points(symbolic_plant, points, ts=ts)
    for kind, ctrl in controllers.items():
        stack = loops_at_points(symbolic_plant, points, ctrl, ts=ts, with_gamma=nonlinear is not None,
                                plants=plants)
        sim = simulate_loops(stack, u_ff, r, ts=ts, limits=limits, noise=noise, nonlinear=nonlinear, theta=theta)
        y = sim.y_measured if sim.y_measured is not None else sim.y
        metrics[kind] = _metrics_where_finite(y, r, sim.u, ts, band=settings.band, wk_channels=wk_channels)
        rho[kind] = np.array([np.max(np.abs(np.linalg.eigvals(A))) for A in stack.A])
        limited[kind] = sim.limited
        del sim
    return BoxVerification(points=tuple(points), labels=tuple(labels), metrics=metrics, spectral_radius=rho,
                           limited=limited, output_names=tuple(symbolic_plant.output_names), settings=settings,
                           steps=int(r.shape[0]))


__all__ += ["VerifySettings", "VERIFY_KEYS", "BoxVerification", "verify_over_box"]
