"""The one CasADi graph walker (studio.symbolic): each semantics against direct CasADi evaluation."""

from __future__ import annotations

from fractions import Fraction

import casadi as ca
import numpy as np
import pytest

from studio.errors import DimensionError, ProblemError
from studio.kernels import compile_casadi
from studio.symbolic import (
    OPS,
    IntervalUnsupported,
    Program,
    Semantics,
    degree_bounds,
    interval_eval,
    numba_source,
    program,
    rational_eval,
    walk,
)

# Random expressions: each builder takes the sub-expression factory ``s`` and keeps the result inside the
# domain of every function (denominators >= 1, logarithms of values >= 1, ...).
_RATIONAL = {
    "add": lambda s: s() + s(),
    "sub": lambda s: s() - s(),
    "mul": lambda s: s() * s(),
    "div": lambda s: s() / (1 + s() ** 2),
    "neg": lambda s: -s(),
    "twice": lambda s: 2 * s(),
    "sq": lambda s: s() ** 2,
    "inv": lambda s: 1 / (1 + s() ** 2),
}
_INTERVAL = dict(_RATIONAL, **{
    "sqrt": lambda s: ca.sqrt(1 + s() ** 2),
    "exp": lambda s: ca.exp(s() / (1 + s() ** 2)),
    "log": lambda s: ca.log(1 + s() ** 2),
    "fabs": lambda s: ca.fabs(s()),
})
_ALL = dict(_INTERVAL, **{
    "sin": lambda s: ca.sin(s()), "cos": lambda s: ca.cos(s()), "tan": lambda s: ca.tan(ca.tanh(s())),
    "asin": lambda s: ca.asin(0.9 * ca.tanh(s())), "acos": lambda s: ca.acos(0.9 * ca.tanh(s())),
    "atan": lambda s: ca.atan(s()), "sinh": lambda s: ca.sinh(ca.tanh(s())),
    "cosh": lambda s: ca.cosh(ca.tanh(s())), "tanh": lambda s: ca.tanh(s()), "asinh": lambda s: ca.asinh(s()),
    "acosh": lambda s: ca.acosh(1 + s() ** 2), "atanh": lambda s: ca.atanh(0.9 * ca.tanh(s())),
    "erf": lambda s: ca.erf(s()), "expm1": lambda s: ca.expm1(ca.tanh(s())),
    "log1p": lambda s: ca.log1p(s() ** 2), "floor": lambda s: ca.floor(s()), "ceil": lambda s: ca.ceil(s()),
    "sign": lambda s: ca.sign(s()), "fmin": lambda s: ca.fmin(s(), s()), "fmax": lambda s: ca.fmax(s(), s()),
    "atan2": lambda s: ca.atan2(s(), s()), "hypot": lambda s: ca.hypot(s(), s()),
    "fmod": lambda s: ca.fmod(s(), 1 + s() ** 2), "copysign": lambda s: ca.copysign(s(), s()),
    "pow": lambda s: ca.exp(ca.tanh(s())) ** ca.tanh(s()), "constpow": lambda s: (1 + s() ** 2) ** 1.5,
    "if_else": lambda s: ca.if_else(s() > s(), s(), s()), "le": lambda s: (s() <= s()) * s(),
    "eq": lambda s: (s() == s()) + (s() != s()), "and": lambda s: ca.logic_and(s() > 0, s() < 1),
    "or": lambda s: ca.logic_or(s() > 0, s() < -1), "not": lambda s: ca.logic_not(s() > 0),
})


def _random_expr(rng, xs, builders, depth):
    if depth == 0 or rng.random() < 0.15:
        if rng.random() < 0.85:
            return xs[int(rng.integers(len(xs)))]
        return ca.SX(float(np.round(rng.uniform(-2, 2), 3)))
    names = sorted(builders)
    build = builders[names[int(rng.integers(len(names)))]]
    return build(lambda: _random_expr(rng, xs, builders, depth - 1))


def _random_function(rng, builders, *, d=3, q=4, depth=4):
    x = ca.SX.sym("x", d)
    xs = [x[i] for i in range(d)]
    out = ca.vertcat(*[_random_expr(rng, xs, builders, depth) for _ in range(q)])
    return ca.Function("f", [x], [ca.densify(out)])


def _used_ops(funs):
    return {OPS[op][0] for f in funs for op, *_ in program(f).instructions if op in OPS}


def _eval(f, pts):
    """Direct CasADi evaluation at the rows of pts (K, d) -> (K, q)."""
    return np.array(f.map(pts.shape[0])(pts.T)).T


# ------------------------------------------------------------------------------------------- walker


def test_rules_name_operations_of_the_one_table():
    from studio import symbolic

    names = {name for name, _ in OPS.values()}
    for cls in (symbolic._Interval, symbolic._Rational, symbolic._Degree, symbolic._NumbaSource):
        assert cls.rules and set(cls.rules) <= names, cls
    # every code of the table is CasADi's code of that name
    for code, (name, _) in OPS.items():
        assert getattr(ca, "OP_" + name.upper()) == code


def test_a_custom_semantics_counts_operations_like_casadi():
    """The walker with a semantics of its own: count the instructions, compare with CasADi's own count."""

    class Count(Semantics):
        rules = {name: (lambda *a: 1 + sum(a)) for name, _ in OPS.values()}

        def constant(self, value):
            return 0

        def input(self, index, entry):
            return 0

        def output(self, index, entry, value):
            self.total = getattr(self, "total", 0) + value

    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.vertcat(x[0] * x[1] + ca.sin(x[0]), ca.exp(x[1]))])
    assert walk(f, Count()).total == 4  # mul, sin, add; exp


def test_not_an_sx_function_is_the_family_error():
    x = ca.MX.sym("x", 2)
    f = ca.Function("f", [x], [x[0] * x[1]])
    with pytest.raises(IntervalUnsupported, match="SX"):
        interval_eval(f, [[0.0, 0.0]], [[1.0, 1.0]])
    with pytest.raises(IntervalUnsupported, match="SX"):
        rational_eval(f, [Fraction(1), Fraction(2)])
    with pytest.raises(ProblemError, match="SX"):
        numba_source(f)
    with pytest.raises(DimensionError, match=r"shape \(K, 2\)"):
        interval_eval(ca.Function("g", [ca.SX.sym("y", 2)], [ca.SX(1.0)]), [[0.0]], [[1.0]])


@pytest.mark.parametrize("evaluate,expr,error", [
    (lambda f: interval_eval(f, [[0.5, 0.5]], [[1.0, 1.0]]), lambda a, b: ca.sin(a) * b, IntervalUnsupported),
    (lambda f: interval_eval(f, [[0.5, 0.5]], [[1.0, 1.0]]), lambda a, b: a ** 2.5, IntervalUnsupported),
    (lambda f: interval_eval(f, [[-0.5, 0.5]], [[1.0, 1.0]]), lambda a, b: ca.sqrt(a), IntervalUnsupported),
    (lambda f: rational_eval(f, [Fraction(1), Fraction(2)]), lambda a, b: ca.sqrt(a) + b, IntervalUnsupported),
    (lambda f: degree_bounds(f), lambda a, b: ca.exp(a) * b, IntervalUnsupported),
    (lambda f: numba_source(f), lambda a, b: ca.erfinv(a) + b, ProblemError),
])
def test_unsupported_operation_raises_the_family_error(evaluate, expr, error):
    x = ca.SX.sym("x", 2)
    with pytest.raises(error):
        evaluate(ca.Function("f", [x], [expr(x[0], x[1])]))


# ----------------------------------------------------------------------------------------- interval


def test_interval_bounds_contain_casadi_values_on_random_expressions():
    rng = np.random.default_rng(10)
    funs = [_random_function(rng, _INTERVAL) for _ in range(40)]
    assert _used_ops(funs) >= set(_RATIONAL) | {"sqrt", "exp", "log", "fabs"}
    for f in funs:
        lo = rng.uniform(-2.0, 1.0, size=(3, 3))
        hi = lo + rng.uniform(0.0, 1.5, size=(3, 3))
        L, H = interval_eval(f, lo, hi)
        for k in range(3):
            pts = lo[k] + rng.random((300, 3)) * (hi[k] - lo[k])
            pts = np.vstack([pts, lo[k], hi[k]])  # the corners too
            vals = _eval(f, pts)
            assert np.isfinite(vals).all()
            assert (vals >= L[k]).all() and (vals <= H[k]).all()


def test_interval_bounds_are_tight_where_the_function_is_monotone():
    """x0 + x1 * x2 on a positive box, and exp: the bounds are the corner values, outward by a few ulps."""
    x = ca.SX.sym("x", 3)
    f = ca.Function("f", [x], [ca.vertcat(x[0] + x[1] * x[2], ca.exp(x[0]) - 1 / x[1])])
    lo, hi = np.array([[0.5, 1.0, 2.0]]), np.array([[1.5, 3.0, 4.0]])
    L, H = interval_eval(f, lo, hi)
    exact_lo, exact_hi = _eval(f, lo)[0], _eval(f, hi)[0]
    assert (L[0] <= exact_lo).all() and (H[0] >= exact_hi).all()
    np.testing.assert_allclose(L[0], exact_lo, rtol=1e-15, atol=0)
    np.testing.assert_allclose(H[0], exact_hi, rtol=1e-15, atol=0)


@pytest.mark.parametrize("e", [0, 1, 3, 4, -1, -2, -3])
def test_interval_integer_power_rule(e):
    """The power rule (CasADi expands integer powers of symbols, so the rule is driven by a hand-written
    program: input, constant exponent, constpow, output) against sampled powers."""
    prog = Program(
        name="power",
        instructions=((ca.OP_INPUT, (0, 0), (0,), None), (ca.OP_CONST, (), (1,), float(e)),
                      (ca.OP_CONSTPOW, (0, 1), (2,), None), (ca.OP_OUTPUT, (2,), (0, 0), None)),
        in_entries=((0,),), out_entries=((0,),), in_sizes=(1,), out_sizes=(1,),
    )
    lo = np.array([[-2.0], [0.5], [-3.0]])
    hi = np.array([[1.5], [2.0], [-0.25]])
    if e < 0:
        lo, hi = lo[1:], hi[1:]  # no box containing zero for a negative power
    L, H = interval_eval(prog, lo, hi)
    for k in range(lo.shape[0]):
        t = np.linspace(lo[k, 0], hi[k, 0], 2001)
        vals = t ** float(e)
        assert L[k, 0] <= vals.min() and vals.max() <= H[k, 0]
        # a single power: the enclosure is the exact range, up to the outward rounding
        assert L[k, 0] >= vals.min() - 1e-12 * max(1.0, abs(vals.min()))
        assert H[k, 0] <= vals.max() + 1e-12 * max(1.0, abs(vals.max()))


# ----------------------------------------------------------------------------------------- rational


def test_rational_evaluation_equals_casadi_to_rounding_on_random_expressions():
    rng = np.random.default_rng(11)
    funs = [_random_function(rng, _RATIONAL) for _ in range(40)]
    assert _used_ops(funs) >= set(_RATIONAL)
    for f in funs:
        for _ in range(5):
            pt = rng.uniform(-2.0, 2.0, 3)
            exact = rational_eval(f, [Fraction(float(v)) for v in pt])
            assert all(isinstance(v, Fraction) for v in exact)
            ref = _eval(f, pt[None])[0]
            scale = max(1.0, float(np.abs(ref).max()))
            np.testing.assert_allclose([float(v) for v in exact], ref, rtol=1e-11, atol=1e-11 * scale)


def test_rational_evaluation_is_exact_where_floating_point_is_not():
    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [(x[0] + x[1]) * (x[0] - x[1]) - x[0] * x[0] + x[1] * x[1]])
    pt = [1.0, 1e-9]
    assert float(np.array(f(pt)).ravel()[0]) != 0.0  # doubles lose x1^2 = 1e-18 against x0^2 = 1
    assert rational_eval(f, [Fraction(v) for v in pt]) == [0]
    g = ca.Function("g", [x], [x[0] / x[1]])
    assert rational_eval(g, [Fraction(1), Fraction(3)]) == [Fraction(1, 3)]
    with pytest.raises(ZeroDivisionError):
        rational_eval(g, [Fraction(1), Fraction(0)])


# ------------------------------------------------------------------------------------------- degree


def test_degree_bounds_of_known_polynomials():
    rng = np.random.default_rng(12)
    x = ca.SX.sym("x", 3)
    for _ in range(30):
        exps = rng.integers(0, 4, size=(int(rng.integers(1, 5)), 3))  # monomials x^e, exponents 0..3
        expr = ca.SX(0.0)
        for row in exps:
            mono = ca.SX(float(rng.uniform(0.5, 2.0)))
            for j, e in enumerate(row):
                for _ in range(int(e)):
                    mono = mono * x[j]
            expr = expr + mono
        degs = degree_bounds(ca.Function("p", [x], [expr]))
        (num, den), = degs.values()
        np.testing.assert_array_equal(num, exps.max(axis=0))  # no cancellation: the bound is the degree
        np.testing.assert_array_equal(den, np.zeros(3))


def test_degree_bounds_of_a_rational_function_per_entry():
    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.vertcat(x[0] / (x[1] * x[1] + 1), ca.SX(1, 1), x[0] * x[0] * x[1] - 1 / x[1])])
    degs = degree_bounds(f)
    assert sorted(degs) == [0, 2]  # the structural zero has no entry
    np.testing.assert_array_equal(degs[0][0], [1, 0])
    np.testing.assert_array_equal(degs[0][1], [0, 2])
    np.testing.assert_array_equal(degs[2][0], [2, 2])  # x0^2 x1 - 1/x1 = (x0^2 x1^2 - 1) / x1
    np.testing.assert_array_equal(degs[2][1], [0, 1])


# -------------------------------------------------------------------------------------------- numba


def test_numba_equals_casadi_on_random_expressions():
    rng = np.random.default_rng(13)
    funs = [_random_function(rng, _ALL, d=3, q=3, depth=4) for _ in range(30)]
    used = _used_ops(funs)
    from studio.symbolic import _NumbaSource

    missing = set(_NumbaSource.rules) - used - {"assign"}  # CasADi emits no assignments for these graphs
    assert not missing, missing
    for i, f in enumerate(funs):
        g = compile_casadi(f, name=f"rand{i}")
        pts = rng.uniform(-2.0, 2.0, size=(20, 3))
        ref = _eval(f, pts)
        out = np.empty(3)
        for k in range(pts.shape[0]):
            g(pts[k], out)
            np.testing.assert_allclose(out, ref[k], rtol=1e-14, atol=1e-14)


def test_numba_source_keeps_the_output_layout_and_structural_zeros():
    x = ca.SX.sym("x", 2, 2)  # a matrix input: dense column-major entries
    e = ca.SX(2, 2)
    e[1, 0] = x[0, 1] * 3.0
    e[0, 1] = ca.inf + x[1, 1] * 0
    f = ca.Function("f", [x], [e])
    src = numba_source(f, name="layout")
    assert src.startswith("def layout(in0, out):") and "math.inf" in src
    g = compile_casadi(f, name="layout")
    xv = np.array([[1.0, 2.0], [3.0, 4.0]])
    out = np.full(4, np.nan)
    g(xv.ravel(order="F"), out)
    np.testing.assert_array_equal(out, np.array(ca.densify(f(xv))).ravel(order="F"))
    assert out[0] == 0.0 and out[3] == 0.0
