"""The one walker of CasADi SX expression graphs, and the four ways the package evaluates them.

A scalar-expression (``SX``) ``casadi.Function`` is a straight-line program: ``fun.n_instructions()``
instructions, each with an operation code (``instruction_id``), the work slots it reads
(``instruction_input``) and writes (``instruction_output``), and a value for constants
(``instruction_constant``). :func:`walk` reads that program once (:func:`program`) and runs it with a
pluggable :class:`Semantics`, which says what a constant, an input entry and each operation mean:

* :func:`interval_eval` -- outward-rounded interval bounds over boxes, vectorised over the boxes (the
  φ-box of the sound cover, docs/methods.md §2.8 step 1);
* :func:`rational_eval` -- exact evaluation in :class:`fractions.Fraction` (the identity proofs of
  :func:`studio.cover.rational_identity`);
* :func:`degree_bounds` -- per-variable degree bounds of the numerator and denominator of a rational
  expression (how many exact evaluations an identity proof needs);
* :func:`numba_source` -- Python source of a function that numba compiles
  (:func:`studio.kernels.compile_casadi`, the simulator's nonlinear plant terms, docs/methods.md §6).

:data:`OPS` is the one table of the operations known here (name and arity per CasADi code); a semantics
gives a rule for the operations it supports, and any other operation raises the semantics' own error:
:class:`IntervalUnsupported` for the three evaluators of the cover, :class:`studio.errors.ProblemError`
for the numba source (a nonlinear term written in the problem file).

Why by hand: CasADi evaluates SX graphs numerically (and generates C), but has no interval arithmetic
with outward rounding, no exact rational arithmetic, no degree count and no numba back end; all four
need the same traversal, so it is written once.

Variables: the entries of the inputs, concatenated in input order, each input in dense column-major
order (for the usual single vector input, entry ``j`` is variable ``j``). Outputs are written at their
dense column-major index; structural zeros stay zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .errors import DimensionError, IntervalUnsupported, ProblemError

__all__ = [
    "IntervalUnsupported",
    "OPS",
    "Program",
    "Semantics",
    "program",
    "walk",
    "interval_eval",
    "rational_eval",
    "degree_bounds",
    "numba_source",
]


# ------------------------------------------------------------------------------------------ op table

_OP_ARITY = {
    # binary
    "add": 2, "sub": 2, "mul": 2, "div": 2, "pow": 2, "constpow": 2, "fmin": 2, "fmax": 2, "atan2": 2,
    "hypot": 2, "fmod": 2, "copysign": 2, "lt": 2, "le": 2, "eq": 2, "ne": 2, "and": 2, "or": 2,
    "if_else_zero": 2,
    # unary
    "assign": 1, "neg": 1, "sq": 1, "twice": 1, "inv": 1, "sqrt": 1, "exp": 1, "log": 1, "sin": 1,
    "cos": 1, "tan": 1, "asin": 1, "acos": 1, "atan": 1, "sinh": 1, "cosh": 1, "tanh": 1, "asinh": 1,
    "acosh": 1, "atanh": 1, "fabs": 1, "floor": 1, "ceil": 1, "erf": 1, "expm1": 1, "log1p": 1,
    "sign": 1, "not": 1,
}

OPS: Mapping[int, tuple[str, int]] = {
    getattr(ca, "OP_" + name.upper()): (name, arity)
    for name, arity in _OP_ARITY.items()
    if hasattr(ca, "OP_" + name.upper())
}
"""CasADi operation code -> (name, arity) of every operation a semantics may give a rule for."""

_CODE_NAMES = {getattr(ca, a): a[3:].lower() for a in dir(ca) if a.startswith("OP_")}


def _op_name(code: int) -> str:
    return _CODE_NAMES.get(code, "unknown")


# ------------------------------------------------------------------------------------------- walker


@dataclass(frozen=True)
class Program:
    """The instructions of an SX function, read once.

    Attributes
    ----------
    name : str
    instructions : tuple of (code, inputs, outputs, constant)
    in_entries : tuple of tuples, per input the dense index of each structural non-zero
    out_entries : tuple of tuples, likewise per output
    in_sizes, out_sizes : tuple of int, dense sizes (``numel``) of the inputs and outputs
    """

    name: str
    instructions: tuple
    in_entries: tuple
    out_entries: tuple
    in_sizes: tuple
    out_sizes: tuple

    @property
    def n_variables(self) -> int:
        return int(sum(self.in_sizes))

    def offset(self, index: int) -> int:
        """Variable number of the first entry of input ``index``."""
        return int(sum(self.in_sizes[:index]))


def _dense(sp) -> tuple:
    return tuple(int(r) + int(c) * sp.size1() for r, c in zip(sp.row(), sp.get_col()))


def program(fun: ca.Function, *, error: type[Exception] = IntervalUnsupported) -> Program:
    """Read the instructions of an SX ``casadi.Function`` (raises ``error`` for anything else)."""
    if isinstance(fun, Program):
        return fun
    if not isinstance(fun, ca.Function):
        raise error(f"expected a casadi.Function of SX expressions, got {type(fun).__name__}")
    if not fun.is_a("SXFunction"):
        raise error(
            f"the function {fun.name()!r} is not built from casadi.SX expressions; build it from SX symbols "
            f"or call .expand() on it first"
        )
    code = []
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        const = float(fun.instruction_constant(k)) if op == ca.OP_CONST else None
        code.append((op, tuple(fun.instruction_input(k)), tuple(fun.instruction_output(k)), const))
    return Program(
        name=fun.name(),
        instructions=tuple(code),
        in_entries=tuple(_dense(fun.sparsity_in(i)) for i in range(fun.n_in())),
        out_entries=tuple(_dense(fun.sparsity_out(i)) for i in range(fun.n_out())),
        in_sizes=tuple(int(fun.sparsity_in(i).numel()) for i in range(fun.n_in())),
        out_sizes=tuple(int(fun.sparsity_out(i).numel()) for i in range(fun.n_out())),
    )


class Semantics:
    """What a walk computes: the value of a constant and of an input entry, one rule per supported
    operation (``rules``: name of :data:`OPS` -> function of the argument values), where a value goes
    when it is written to a work slot (``store``) and to an output (``output``).

    ``error`` is the exception raised for an operation without a rule (and for a function that is not
    an SX function); ``supported`` says in the message what to use instead.
    """

    error: type[Exception] = IntervalUnsupported
    supported: str = ""
    rules: Mapping[str, Callable] = {}

    def constant(self, value: float) -> object:
        raise NotImplementedError

    def input(self, index: int, entry: int) -> object:
        raise NotImplementedError

    def store(self, slot: int, value: object) -> object:
        return value

    def output(self, index: int, entry: int, value: object) -> None:
        raise NotImplementedError

    def unsupported(self, prog: Program, code: int) -> Exception:
        return self.error(
            f"operation {_op_name(code)} (code {code}) in {prog.name!r} is not supported here; {self.supported}"
        )


def walk(fun: ca.Function | Program, semantics: Semantics) -> Semantics:
    """Run the instructions of ``fun`` (an SX ``casadi.Function`` or its :class:`Program`) with
    ``semantics``; returns the semantics, which holds what the walk produced."""
    prog = program(fun, error=semantics.error)
    rules = semantics.rules
    w: dict = {}
    for op, ins, outs, const in prog.instructions:
        if op == ca.OP_CONST:
            w[outs[0]] = semantics.store(outs[0], semantics.constant(const))
        elif op == ca.OP_INPUT:
            w[outs[0]] = semantics.store(outs[0], semantics.input(ins[0], prog.in_entries[ins[0]][ins[1]]))
        elif op == ca.OP_OUTPUT:
            semantics.output(outs[0], prog.out_entries[outs[0]][outs[1]], w[ins[0]])
        else:
            name, arity = OPS.get(op, (None, 0))
            rule = rules.get(name)
            if rule is None:
                raise semantics.unsupported(prog, op)
            w[outs[0]] = semantics.store(outs[0], rule(*[w[i] for i in ins[:arity]]))
    return semantics


def _one_output(prog: Program, error=DimensionError):
    if len(prog.out_sizes) != 1:
        raise error(f"the function {prog.name!r} must have one output; it has {len(prog.out_sizes)}")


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


def _isqrt(x):
    a, b = x
    with np.errstate(invalid="ignore"):
        r = (np.where(a < 0, np.nan, np.sqrt(np.maximum(a, 0))), np.sqrt(np.maximum(b, 0)))
    if np.isnan(r[0]).any():
        raise IntervalUnsupported("sqrt of an interval reaching below zero")
    return r


def _ilog(x):
    a, b = x
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(a <= 0, -np.inf, np.log(np.maximum(a, 1e-300))), np.log(b)


def _ipow(x, y):
    (a, b), (c, d) = x, y
    e = float(c[0])
    if not (np.all(c == e) and np.all(d == e) and e == int(e)):
        raise IntervalUnsupported("powers are bounded only for constant integer exponents")
    e = int(e)
    base = (a, b) if e >= 0 else _iinv(a, b)
    e = abs(e)
    if e == 0:
        return np.ones_like(a), np.ones_like(a)
    if e % 2 == 1:
        return base[0] ** e, base[1] ** e
    sq = _isq(*base)
    return sq[0] ** (e // 2), sq[1] ** (e // 2)


def _outward(rule):
    def rounded(*args):
        lo, hi = rule(*args)
        return _down(lo), _up(hi)

    return rounded


_INTERVAL_RULES = {
    name: _outward(rule)
    for name, rule in {
        "assign": lambda x: x,
        "add": lambda x, y: (x[0] + y[0], x[1] + y[1]),
        "sub": lambda x, y: (x[0] - y[1], x[1] - y[0]),
        "mul": lambda x, y: _imul(x[0], x[1], y[0], y[1]),
        "div": lambda x, y: _imul(x[0], x[1], *_iinv(y[0], y[1])),
        "neg": lambda x: (-x[1], -x[0]),
        "twice": lambda x: (2 * x[0], 2 * x[1]),
        "sq": lambda x: _isq(x[0], x[1]),
        "inv": lambda x: _iinv(x[0], x[1]),
        "sqrt": _isqrt,
        "exp": lambda x: (np.exp(x[0]), np.exp(x[1])),
        "log": _ilog,
        "fabs": lambda x: (np.where(x[0] >= 0, x[0], np.where(x[1] <= 0, -x[1], 0.0)), np.maximum(-x[0], x[1])),
        "constpow": _ipow,
        "pow": _ipow,
    }.items()
}


class _Interval(Semantics):
    error = IntervalUnsupported
    supported = "the interval evaluator bounds + - * / ** sqrt exp log abs"
    rules = _INTERVAL_RULES

    def __init__(self, prog, lo, hi):
        self.lo, self.hi = lo, hi
        K = lo.shape[0]
        self.offsets = [prog.offset(i) for i in range(len(prog.in_sizes))]
        self.out_lo = np.zeros((K, prog.out_sizes[0]))
        self.out_hi = np.zeros((K, prog.out_sizes[0]))
        self.K = K

    def constant(self, value):
        return np.full(self.K, value), np.full(self.K, value)

    def input(self, index, entry):
        j = self.offsets[index] + entry
        return self.lo[:, j].copy(), self.hi[:, j].copy()

    def output(self, index, entry, value):
        self.out_lo[:, entry], self.out_hi[:, entry] = value


def interval_eval(fun: ca.Function | Program, lo: ArrayLike, hi: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded interval enclosure of a CasADi SX function of one vector input over boxes.

    Parameters
    ----------
    fun : casadi.Function or Program
        SX function with one input (d,) and one output (q entries, dense column-major).
    lo, hi : (K, d) arrays
        K boxes, evaluated at once (vectorised over the boxes).

    Returns
    -------
    out_lo, out_hi : (K, q) arrays with ``out_lo <= f(θ) <= out_hi`` for every θ in each box.

    Raises
    ------
    IntervalUnsupported
        If the expression uses an operation other than ``+ - * /``, negation, squares, integer powers,
        ``sqrt``, ``exp``, ``log``, ``abs`` (or is not an SX function).
    """
    prog = program(fun, error=IntervalUnsupported)
    _one_output(prog)
    lo = np.atleast_2d(np.asarray(lo, dtype=float))
    hi = np.atleast_2d(np.asarray(hi, dtype=float))
    if lo.shape != hi.shape or lo.shape[1] != prog.n_variables:
        raise DimensionError(
            f"interval_eval of {prog.name!r}: lo and hi must both have shape (K, {prog.n_variables}); "
            f"got {lo.shape} and {hi.shape}"
        )
    sem = walk(prog, _Interval(prog, lo, hi))
    return sem.out_lo, sem.out_hi


# ----------------------------------------------------------------------- exact rational arithmetic

_RATIONAL_RULES = {
    "assign": lambda a: a,
    "add": lambda a, b: a + b,
    "sub": lambda a, b: a - b,
    "mul": lambda a, b: a * b,
    "div": lambda a, b: a / b,
    "neg": lambda a: -a,
    "twice": lambda a: 2 * a,
    "sq": lambda a: a * a,
    "inv": lambda a: 1 / a,
}


class _Rational(Semantics):
    error = IntervalUnsupported
    supported = "exact rational evaluation needs + - * / only"
    rules = _RATIONAL_RULES

    def __init__(self, prog, theta):
        self.theta = theta
        self.offsets = [prog.offset(i) for i in range(len(prog.in_sizes))]
        self.out = [Fraction(0)] * prog.out_sizes[0]

    def constant(self, value):
        return Fraction(value)

    def input(self, index, entry):
        return self.theta[self.offsets[index] + entry]

    def output(self, index, entry, value):
        self.out[entry] = value


def rational_eval(fun: ca.Function | Program, theta: Sequence[Fraction]) -> list[Fraction]:
    """Exact value of a rational SX function at a rational point.

    Every constant is taken as the rational number its double represents, every operation is done in
    :class:`fractions.Fraction` arithmetic. Returns the output entries (dense column-major) as Fractions.

    Raises
    ------
    IntervalUnsupported
        For an operation other than ``+ - * /``, negation, doubling, squares, inverses.
    ZeroDivisionError
        Where a denominator vanishes at ``theta``.
    """
    prog = program(fun, error=IntervalUnsupported)
    _one_output(prog)
    if len(theta) != prog.n_variables:
        raise DimensionError(f"rational_eval of {prog.name!r}: theta has {len(theta)} entries, expected "
                             f"{prog.n_variables}")
    return walk(prog, _Rational(prog, theta)).out


# ---------------------------------------------------------------------------------- degree bounds


def _deg_sum(a, b):
    (na, da), (nb, db) = a, b
    return np.maximum(na + db, nb + da), da + db


_DEGREE_RULES = {
    "assign": lambda a: a,
    "neg": lambda a: a,
    "twice": lambda a: a,
    "add": _deg_sum,
    "sub": _deg_sum,
    "mul": lambda a, b: (a[0] + b[0], a[1] + b[1]),
    "div": lambda a, b: (a[0] + b[1], a[1] + b[0]),
    "sq": lambda a: (2 * a[0], 2 * a[1]),
    "inv": lambda a: (a[1], a[0]),
}


class _Degree(Semantics):
    error = IntervalUnsupported
    supported = "the degree count (identity test) needs + - * / only"
    rules = _DEGREE_RULES

    def __init__(self, prog):
        self.d = prog.n_variables
        self.offsets = [prog.offset(i) for i in range(len(prog.in_sizes))]
        self.zero = np.zeros(self.d, dtype=int)
        self.out = {}

    def constant(self, value):
        return self.zero, self.zero

    def input(self, index, entry):
        e = self.zero.copy()
        e[self.offsets[index] + entry] = 1
        return e, self.zero

    def output(self, index, entry, value):
        self.out[entry] = value


def degree_bounds(fun: ca.Function | Program) -> dict:
    """Per-variable degree bounds of each output entry of a rational SX function.

    Every intermediate value is treated as ``N/D`` with polynomials N and D; the rules bound
    ``deg_j N`` and ``deg_j D`` for every variable j (``N_a/D_a ± N_b/D_b = (N_a D_b ± N_b D_a)/(D_a D_b)``
    and so on), without cancellation, so the bounds are upper bounds of the reduced fraction's degrees.

    Returns
    -------
    dict : dense output entry -> (numerator degrees (d,), denominator degrees (d,)) integer arrays,
        for the structural non-zeros of the output.
    """
    prog = program(fun, error=IntervalUnsupported)
    _one_output(prog)
    return walk(prog, _Degree(prog)).out


# -------------------------------------------------------------------------------------- numba source


def _fmt_rule(fmt):
    return lambda *args: fmt.format(a=args[0], b=args[1] if len(args) > 1 else "")


_NUMBA_FORMATS = {
    "add": "({a} + {b})", "sub": "({a} - {b})", "mul": "({a} * {b})",
    "div": "({a} / {b})", "pow": "({a} ** {b})", "constpow": "({a} ** {b})",
    "fmin": "min({a}, {b})", "fmax": "max({a}, {b})", "atan2": "math.atan2({a}, {b})",
    "hypot": "math.hypot({a}, {b})", "fmod": "np.fmod({a}, {b})",  # numba has no math.fmod
    "copysign": "math.copysign({a}, {b})",
    "lt": "(1.0 if {a} < {b} else 0.0)", "le": "(1.0 if {a} <= {b} else 0.0)",
    "eq": "(1.0 if {a} == {b} else 0.0)", "ne": "(1.0 if {a} != {b} else 0.0)",
    "and": "(1.0 if ({a} != 0.0 and {b} != 0.0) else 0.0)",
    "or": "(1.0 if ({a} != 0.0 or {b} != 0.0) else 0.0)",
    "if_else_zero": "({b} if {a} != 0.0 else 0.0)",
    "assign": "{a}", "neg": "(-{a})", "sq": "({a} * {a})", "twice": "(2.0 * {a})",
    "inv": "(1.0 / {a})", "sqrt": "math.sqrt({a})", "exp": "math.exp({a})",
    "log": "math.log({a})", "sin": "math.sin({a})", "cos": "math.cos({a})",
    "tan": "math.tan({a})", "asin": "math.asin({a})", "acos": "math.acos({a})",
    "atan": "math.atan({a})", "sinh": "math.sinh({a})", "cosh": "math.cosh({a})",
    "tanh": "math.tanh({a})", "asinh": "math.asinh({a})", "acosh": "math.acosh({a})",
    "atanh": "math.atanh({a})", "fabs": "abs({a})", "floor": "math.floor({a})",
    "ceil": "math.ceil({a})", "erf": "math.erf({a})", "expm1": "math.expm1({a})",
    "log1p": "math.log1p({a})",
    "sign": "(1.0 if {a} > 0.0 else (-1.0 if {a} < 0.0 else 0.0))",
    "not": "(1.0 if {a} == 0.0 else 0.0)",
}


class _NumbaSource(Semantics):
    error = ProblemError
    rules = {name: _fmt_rule(fmt) for name, fmt in _NUMBA_FORMATS.items()}

    def __init__(self, prog, name):
        args = [f"in{i}" for i in range(len(prog.in_sizes))]
        self.lines = [f"def {name}({', '.join(args)}, out):",
                      f"    for _i in range({prog.out_sizes[0]}):",
                      "        out[_i] = 0.0"]

    def constant(self, value):
        if math.isfinite(value):
            return repr(value)
        return "math.nan" if math.isnan(value) else ("math.inf" if value > 0 else "-math.inf")

    def input(self, index, entry):
        return f"in{index}[{entry}]"

    def store(self, slot, value):
        self.lines.append(f"    w{slot} = {value}")
        return f"w{slot}"

    def output(self, index, entry, value):
        self.lines.append(f"    out[{entry}] = {value}")

    def unsupported(self, prog, code):
        return ProblemError(
            f"the nonlinear term {prog.name} uses the CasADi operation {_op_name(code)} (id {code}), which the "
            f"simulator cannot compile; write it with arithmetic, powers, exp/log, trigonometric functions, "
            f"fabs, fmin/fmax, comparisons or if_else"
        )


def numba_source(fun: ca.Function, *, name: str = "f") -> str:
    """Python source of ``def name(in_0, ..., in_{k-1}, out)`` computing an SX function with scalar
    ``math`` operations only (so that ``numba.njit`` compiles it).

    Each ``in_i`` is a 1-D float array with the dense entries of input i (column-major); ``out``
    receives the dense entries of the single output. The source refers to the modules ``math`` and
    ``np`` (NumPy, for ``fmod``, which numba does not take from ``math``).

    Raises
    ------
    ProblemError
        For an operation without a scalar counterpart here (e.g. ``erfinv``), or a function that is not
        an SX function or has more than one output.
    """
    prog = program(fun, error=ProblemError)
    _one_output(prog, error=ProblemError)
    return "\n".join(walk(prog, _NumbaSource(prog, name)).lines)
