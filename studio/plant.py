"""Stage *plant*: continuous-time models of rig and specimen as CasADi functions of named parameters.

This is the only module that builds models with CasADi. A plant is given either by a builder name
(:func:`quarter_car`, paper.md "The example") or by matrices whose entries are arithmetic expressions of
named parameters (e.g. ``"-c_c/m_c"``), parsed with Python's :mod:`ast` into CasADi SX (never ``eval``).

The result, :class:`SymbolicPlant`, holds ``A(θ)``, ``B(θ)``, ``C(θ)`` as named ``casadi.Function`` objects
of one parameter vector θ (ordered as :attr:`SymbolicPlant.param_names`) and their Jacobians in θ.
Conversion from CasADi ``DM`` to NumPy happens in one place, :meth:`SymbolicPlant.matrices`.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import DimensionError, ExpressionError, ProblemError

__all__ = ["SymbolicPlant", "parse_expression", "plant_from_matrices", "quarter_car", "BUILDERS", "symbolic_plant"]

_BINOPS = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}
_UNOPS = {ast.UAdd: lambda a: a, ast.USub: lambda a: -a}
_FUNCS = {
    "sqrt": ca.sqrt,
    "exp": ca.exp,
    "log": ca.log,
    "sin": ca.sin,
    "cos": ca.cos,
    "tan": ca.tan,
    "abs": ca.fabs,
}
_CONSTS = {"pi": math.pi}


def parse_expression(text, symbols: Mapping[str, ca.SX], *, where: str = "expression") -> ca.SX:
    """Parse an arithmetic expression of named parameters into CasADi SX.

    Allowed: numbers, parameter names, ``+ - * / **``, unary ``-``, parentheses, the functions
    ``sqrt exp log sin cos tan abs`` and the constant ``pi``. Anything else (attribute access, calls of
    other names, comparisons, ...) raises :class:`ExpressionError`; nothing is ever evaluated by Python.

    Parameters
    ----------
    text : str or number
        The entry, e.g. ``"-(c_c + c_w)/m_w"`` or ``0``.
    symbols : mapping of name to SX scalar
    where : str
        Location used in error messages, e.g. ``"plant.A[2][0]"``.
    """
    if isinstance(text, bool):
        raise ExpressionError(f"{where}: got the boolean {text!r}; write a number or an expression string")
    if isinstance(text, (int, float)):
        return ca.SX(float(text))
    if not isinstance(text, str):
        raise ExpressionError(
            f"{where}: expected a number or an expression string such as \"-c_c/m_c\", got {type(text).__name__}"
        )
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"{where}: cannot parse {text!r} ({exc.msg}); write e.g. \"-c_c/m_c\"") from None

    def build(node):
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(
            node.value, bool
        ):
            return ca.SX(float(node.value))
        if isinstance(node, ast.Name):
            if node.id in symbols:
                return symbols[node.id]
            if node.id in _CONSTS:
                return ca.SX(_CONSTS[node.id])
            raise ExpressionError(
                f"{where}: unknown name {node.id!r} in {text!r}; known parameters: {sorted(symbols)}"
                f" (add it to [parameters.model] and [parameters.system])"
            )
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            return _BINOPS[type(node.op)](build(node.left), build(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNOPS:
            return _UNOPS[type(node.op)](build(node.operand))
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in _FUNCS
            and len(node.args) == 1
            and not node.keywords
        ):
            return _FUNCS[node.func.id](build(node.args[0]))
        raise ExpressionError(
            f"{where}: {ast.dump(node)[:60]}... is not allowed in {text!r}; only numbers, parameter names, "
            f"+ - * / **, parentheses and {sorted(_FUNCS)} are"
        )

    return build(tree)


@dataclass(frozen=True)
class SymbolicPlant:
    """Continuous-time plant ``ẋ = A(θ)x + B(θ)u``, ``y = C(θ)x`` (stage *plant*).

    Attributes
    ----------
    name : str
    param_names : tuple of str
        Order of the parameter vector θ of every function.
    state_names, input_names, output_names : tuple of str
    A_fun, B_fun, C_fun : casadi.Function
        ``θ -> A (n,n)``, ``θ -> B (n,m)``, ``θ -> C (p,n)``, in SI units.
    jac_fun : casadi.Function
        ``θ -> (dvec(A)/dθ, dvec(B)/dθ, dvec(C)/dθ)`` (column-major vec, as CasADi).
    """

    name: str
    param_names: tuple
    state_names: tuple
    input_names: tuple
    output_names: tuple
    A_fun: ca.Function
    B_fun: ca.Function
    C_fun: ca.Function
    jac_fun: ca.Function

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return len(self.input_names)

    @property
    def p(self) -> int:
        return len(self.output_names)

    def theta(self, params: Mapping[str, float]) -> np.ndarray:
        """Parameter vector in :attr:`param_names` order; every name must be given."""
        missing = [k for k in self.param_names if k not in params]
        if missing:
            raise ProblemError(
                f"plant {self.name!r} needs parameters {missing}, which were not given; "
                f"give all of {list(self.param_names)}"
            )
        return np.array([float(params[k]) for k in self.param_names], dtype=float)

    def matrices(self, params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Numeric ``(Ac, Bc, C)`` at the given parameter values (the one DM -> NumPy choke point)."""
        th = self.theta(params)
        Ac = np.array(self.A_fun(th), dtype=float).reshape(self.n, self.n)
        Bc = np.array(self.B_fun(th), dtype=float).reshape(self.n, self.m)
        C = np.array(self.C_fun(th), dtype=float).reshape(self.p, self.n)
        for nm, M in (("A", Ac), ("B", Bc), ("C", C)):
            if not np.all(np.isfinite(M)):
                raise ProblemError(
                    f"plant {self.name!r}: {nm} has non-finite entries at parameters {dict(params)} "
                    f"(division by zero?); check the parameter values"
                )
        return Ac, Bc, C


def _make(name, theta_syms, A, B, C, state_names, input_names, output_names) -> SymbolicPlant:
    theta = ca.vertcat(*theta_syms) if theta_syms else ca.SX(0, 1)
    param_names = tuple(s.name() for s in theta_syms)
    A_fun = ca.Function(f"{name}_A", [theta], [A], ["theta"], ["A"])
    B_fun = ca.Function(f"{name}_B", [theta], [B], ["theta"], ["B"])
    C_fun = ca.Function(f"{name}_C", [theta], [C], ["theta"], ["C"])
    jac_fun = ca.Function(
        f"{name}_jac",
        [theta],
        [ca.jacobian(ca.vec(A), theta), ca.jacobian(ca.vec(B), theta), ca.jacobian(ca.vec(C), theta)],
        ["theta"],
        ["dA", "dB", "dC"],
    )
    return SymbolicPlant(
        name=name,
        param_names=param_names,
        state_names=tuple(state_names),
        input_names=tuple(input_names),
        output_names=tuple(output_names),
        A_fun=A_fun,
        B_fun=B_fun,
        C_fun=C_fun,
        jac_fun=jac_fun,
    )


def _matrix(rows, symbols, where) -> ca.SX:
    if not isinstance(rows, (list, tuple)) or not rows or not all(isinstance(r, (list, tuple)) for r in rows):
        raise ProblemError(f"{where}: expected a list of rows (a list of lists), got {rows!r:.80}")
    width = len(rows[0])
    for i, r in enumerate(rows):
        if len(r) != width:
            raise DimensionError(f"{where}: row {i} has {len(r)} entries, row 0 has {width}; rows must be equal")
    M = ca.SX.zeros(len(rows), width)
    for i, r in enumerate(rows):
        for j, entry in enumerate(r):
            M[i, j] = parse_expression(entry, symbols, where=f"{where}[{i}][{j}]")
    return M


def plant_from_matrices(
    *,
    name: str,
    param_names: Sequence[str],
    A,
    B,
    C,
    state_names: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str],
) -> SymbolicPlant:
    """Build a :class:`SymbolicPlant` from matrices of expression strings (problem file ``[plant]``).

    Shapes are checked: A square (n,n), B (n,m), C (p,n), with p = len(output_names).
    """
    symbols = {k: ca.SX.sym(k) for k in param_names}
    As = _matrix(A, symbols, "plant.A")
    Bs = _matrix(B, symbols, "plant.B")
    Cs = _matrix(C, symbols, "plant.C")
    n = As.shape[0]
    if As.shape != (n, n):
        raise DimensionError(f"plant.A has shape {As.shape}, expected a square matrix (n, n)")
    if Bs.shape[0] != n:
        raise DimensionError(f"plant.B has shape {Bs.shape}, expected ({n}, m): one row per state")
    if Cs.shape[1] != n:
        raise DimensionError(f"plant.C has shape {Cs.shape}, expected (p, {n}): one column per state")
    if Cs.shape[0] != len(output_names):
        raise DimensionError(
            f"plant.C has {Cs.shape[0]} rows but {len(output_names)} outputs are named {list(output_names)}; "
            f"give one name per row of C"
        )
    state_names = tuple(state_names) if state_names else tuple(f"x{i}" for i in range(n))
    input_names = tuple(input_names) if input_names else tuple(f"u{i}" for i in range(Bs.shape[1]))
    if len(state_names) != n:
        raise DimensionError(f"plant.states names {len(state_names)} states, A has {n}")
    if len(input_names) != Bs.shape[1]:
        raise DimensionError(f"plant.inputs names {len(input_names)} inputs, B has {Bs.shape[1]} columns")
    return _make(name, [symbols[k] for k in param_names], As, Bs, Cs, state_names, input_names, output_names)


QUARTER_CAR_PARAMS = ("m_c", "m_w", "c_c", "c_w", "d_c")
QUARTER_CAR_OUTPUTS = (
    "body_displacement",
    "wheel_displacement",
    "body_velocity",
    "wheel_velocity",
    "body_acceleration",
    "wheel_acceleration",
    "suspension_deflection",
)


def quarter_car(*, outputs: Sequence[str] = ("body_velocity", "body_acceleration")) -> SymbolicPlant:
    """Quarter car on a test platform (paper.md, "The example").

    State ``x = [x_c, x_w, ẋ_c, ẋ_w]``, input ``u = x_0`` (base displacement under the tyre), parameters
    ``m_c, m_w, c_c, c_w, d_c`` (kg, kg, N/m, N/m, N s/m). Outputs are chosen by name from
    :data:`QUARTER_CAR_OUTPUTS`; the paper's are body velocity and body acceleration. Every output is a
    function of the state only (D = 0), as the method requires.
    """
    s = {k: ca.SX.sym(k) for k in QUARTER_CAR_PARAMS}
    m_c, m_w, c_c, c_w, d_c = (s[k] for k in QUARTER_CAR_PARAMS)
    A = ca.SX.zeros(4, 4)
    A[0, 2] = 1
    A[1, 3] = 1
    A[2, 0], A[2, 1], A[2, 2], A[2, 3] = -c_c / m_c, c_c / m_c, -d_c / m_c, d_c / m_c
    A[3, 0], A[3, 1], A[3, 2], A[3, 3] = c_c / m_w, -(c_c + c_w) / m_w, d_c / m_w, -d_c / m_w
    B = ca.SX.zeros(4, 1)
    B[3, 0] = c_w / m_w
    rows = {
        "body_displacement": ca.horzcat(1, 0, 0, 0),
        "wheel_displacement": ca.horzcat(0, 1, 0, 0),
        "body_velocity": ca.horzcat(0, 0, 1, 0),
        "wheel_velocity": ca.horzcat(0, 0, 0, 1),
        "body_acceleration": A[2, :],
        "wheel_acceleration": A[3, :],
        "suspension_deflection": ca.horzcat(1, -1, 0, 0),
    }
    outputs = tuple(outputs)
    bad = [o for o in outputs if o not in rows]
    if bad or not outputs:
        raise ProblemError(
            f"quarter_car: unknown outputs {bad or '(none given)'}; choose from {list(QUARTER_CAR_OUTPUTS)}"
        )
    # The wheel acceleration depends on the input directly (D != 0): the method needs y = Cx.
    if "wheel_acceleration" in outputs:
        raise ProblemError(
            "quarter_car: 'wheel_acceleration' has a direct feed-through from the base displacement (D != 0), "
            "which the method (y = Cx, relative degree one) does not allow; use wheel_velocity instead"
        )
    C = ca.vertcat(*[rows[o] for o in outputs])
    return _make(
        "quarter_car",
        [s[k] for k in QUARTER_CAR_PARAMS],
        A,
        B,
        C,
        ("x_c", "x_w", "xdot_c", "xdot_w"),
        ("x_0",),
        outputs,
    )


BUILDERS = {"quarter_car": quarter_car}


def symbolic_plant(spec, parameters, *, name: str = "plant") -> SymbolicPlant:
    """The CasADi plant a problem's ``[plant]`` section names: a builder or expression matrices.

    Parameters
    ----------
    spec : studio.problem.PlantSpec
    parameters : studio.problem.ParameterSpec
        Its ``model`` values name the parameters (every one the plant uses must be given; a builder's
        plant may not be given others).
    name : str
        Name of a matrix-form plant (the problem's name).
    """
    if spec.builder is not None:
        if spec.builder not in BUILDERS:
            raise ProblemError(f"[plant].builder {spec.builder!r} is unknown; available builders: {sorted(BUILDERS)}")
        sp = BUILDERS[spec.builder](outputs=spec.outputs)
    else:
        sp = plant_from_matrices(
            name=name, param_names=list(parameters.model), A=[list(r) for r in spec.A],
            B=[list(r) for r in spec.B], C=[list(r) for r in spec.C], state_names=spec.states,
            input_names=spec.inputs, output_names=spec.outputs,
        )
    missing = [k for k in sp.param_names if k not in parameters.model]
    if missing:
        raise ProblemError(f"[parameters.model] is missing {missing}, which plant {sp.name!r} needs")
    unused = [k for k in parameters.model if k not in sp.param_names]
    if unused and spec.builder is not None:
        raise ProblemError(
            f"[parameters.model] has {unused}, which plant {sp.name!r} does not use; its parameters are "
            f"{list(sp.param_names)}"
        )
    return sp
