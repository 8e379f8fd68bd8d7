"""Stage *plant*: continuous-time models of rig and specimen as CasADi functions of named parameters.

This is the only module that builds models with CasADi. A plant is given either by a builder name
(:func:`quarter_car`, docs/paper.md "The example"; :func:`half_car` and :func:`full_car` for two-post and
four-post rigs with several drives) or by matrices whose entries are arithmetic expressions of
named parameters (e.g. ``"-c_c/m_c"``), parsed with Python's :mod:`ast` into CasADi SX (never ``eval``).

The result, :class:`SymbolicPlant`, holds ``A(θ)``, ``B(θ)``, ``C(θ)`` as named ``casadi.Function`` objects
of one parameter vector θ (ordered as :attr:`SymbolicPlant.param_names`) and their Jacobians in θ.
Conversion from CasADi ``DM`` to NumPy happens in one place, :meth:`SymbolicPlant.matrices`.

Every parameter, output and input may carry a unit and every output and input a physical quantity from
one vocabulary, :data:`QUANTITIES` (used for ISO 2631 weighting of accelerations, axis labels and CSV
headers). The vehicle builders share one assembly, :func:`_vehicle`: generalised coordinates
``q = [body dofs; wheel displacements]``, ``M q̈ + D q̇ + K q = K_t u`` with the suspension acting between
each wheel and the body point above it, written out by hand in CasADi so that the matrices stay symbolic
in the parameters (the Jacobians in θ, the interval bounds and the rational lift of the box need that).
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .errors import DimensionError, ExpressionError, ProblemError, StructureError
from .problem import ACTUATORS

if TYPE_CHECKING:
    from .problem import ParameterSpec, PlantSpec

__all__ = [
    "SymbolicPlant",
    "parse_expression",
    "plant_from_matrices",
    "quarter_car",
    "half_car",
    "full_car",
    "BUILDERS",
    "QUANTITIES",
    "QUANTITY_UNITS",
    "QUARTER_CAR_PARAMS",
    "QUARTER_CAR_OUTPUTS",
    "HALF_CAR_PARAMS",
    "HALF_CAR_OUTPUTS",
    "FULL_CAR_PARAMS",
    "FULL_CAR_OUTPUTS",
    "symbolic_plant",
    "contact_points",
    "plant_from_discrete",
    "check_physical",
    "POSITIVE_PARAMETERS",
    "builder_signal_unit",
    "ACTUATORS",
    "with_actuator",
    "actuator_parameters",
    "refuse_delay",
    "actuator_outputs",
]

#: The physical quantities an output or input may be (one vocabulary for the whole package).
QUANTITIES = (
    "displacement",
    "velocity",
    "acceleration",
    "angle",
    "angular_velocity",
    "angular_acceleration",
    "force",
    "other",
)
#: SI unit of each quantity as written in problem files, axis labels and CSV headers.
QUANTITY_UNITS = {
    "displacement": "m",
    "velocity": "m/s",
    "acceleration": "m/s^2",
    "angle": "rad",
    "angular_velocity": "rad/s",
    "angular_acceleration": "rad/s^2",
    "force": "N",
    "other": "",
}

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


def parse_expression(text: str, symbols: Mapping[str, ca.SX], *, where: str = "expression") -> ca.SX:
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
    if len(text) > 10_000:
        raise ExpressionError(f"{where}: the expression has {len(text)} characters; at most 10,000 are allowed "
                              f"(write long sums as separate matrix entries or parameters)")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except RecursionError:
        raise ExpressionError(f"{where}: the expression is nested too deeply to parse; simplify it") from None
    except SyntaxError as exc:
        raise ExpressionError(f"{where}: cannot parse {text!r} ({exc.msg}); write e.g. \"-c_c/m_c\"") from None

    def build(node):
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(
            node.value, bool
        ):
            try:
                x = float(node.value)
            except OverflowError:  # an integer of hundreds of digits
                x = math.inf
            if not math.isfinite(x):
                shown = text if len(text) <= 60 else text[:57] + "..."
                raise ExpressionError(f"{where}: a number in {shown!r} is beyond the float range (|x| < 1.8e308); "
                                      f"write physical values, e.g. 1.5e20")
            return ca.SX(x)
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

    try:
        return build(tree)
    except RecursionError:
        raise ExpressionError(f"{where}: the expression is nested too deeply ({len(text)} characters); write it "
                              f"with fewer nested operations (e.g. as a parameter)") from None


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
    param_units : mapping of str to str, optional
        Unit of each parameter as written in problem files (``"kg"``, ``"N/m"``, ``"N s/m"``, ``"kg m^2"``,
        ``"m"``); read-only; names must be parameters. Empty when unknown.
    output_units, input_units : tuple of str, optional
        One unit per output / input (e.g. ``"m/s^2"``), or empty when unknown.
    output_quantities, input_quantities : tuple of str, optional
        One word of :data:`QUANTITIES` per output / input (``"acceleration"`` outputs get the ISO 2631
        weighting), or empty when unknown.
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
    param_units: Mapping[str, str] = field(default_factory=dict)
    output_units: tuple = ()
    input_units: tuple = ()
    output_quantities: tuple = ()
    input_quantities: tuple = ()
    delay_samples: int = 0

    def __post_init__(self):
        k = self.delay_samples
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise ProblemError(f"plant {self.name!r}: delay_samples must be an integer >= 0, got {k!r}")
        object.__setattr__(self, "delay_samples", int(k))
        units = dict(self.param_units or {})
        unknown = [k for k in units if k not in self.param_names]
        if unknown:
            raise ProblemError(
                f"plant {self.name!r}: units given for {unknown}, which are not parameters; "
                f"the parameters are {list(self.param_names)}"
            )
        bad = {k: v for k, v in units.items() if not isinstance(v, str)}
        if bad:
            raise ProblemError(f"plant {self.name!r}: parameter units must be strings such as \"N/m\", got {bad}")
        object.__setattr__(self, "param_units", MappingProxyType(units))
        for attr, names, kind in (
            ("output_units", self.output_names, "output"),
            ("input_units", self.input_names, "input"),
            ("output_quantities", self.output_names, "output"),
            ("input_quantities", self.input_names, "input"),
        ):
            vals = tuple(getattr(self, attr) or ())
            if vals and len(vals) != len(names):
                raise DimensionError(
                    f"plant {self.name!r}: {attr} has {len(vals)} entries, expected one per {kind} "
                    f"({len(names)}: {list(names)}), or none"
                )
            if not all(isinstance(v, str) for v in vals):
                raise ProblemError(f"plant {self.name!r}: {attr} must be strings, got {list(vals)}")
            if attr.endswith("quantities"):
                wrong = [v for v in vals if v not in QUANTITIES]
                if wrong:
                    raise ProblemError(
                        f"plant {self.name!r}: {attr} has {wrong}, which are not quantities; "
                        f"choose from {list(QUANTITIES)}"
                    )
            object.__setattr__(self, attr, vals)

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def delay_state_names(self) -> tuple:
        """Names of the shift states the sampled plant gets for the computation delay: ``<input>_d1`` holds the
        drive of one sample ago, ..., ``<input>_d<k>`` the one applied now (:func:`studio.discretize.delayed`)."""
        return tuple(f"{u}_d{j}" for j in range(1, self.delay_samples + 1) for u in self.input_names)

    @property
    def sampled_state_names(self) -> tuple:
        """State names of the sampled plant: the continuous states, then :attr:`delay_state_names`."""
        return tuple(self.state_names) + self.delay_state_names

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


def _make(name, theta_syms, A, B, C, state_names, input_names, output_names, **units) -> SymbolicPlant:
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
        **units,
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
    A: Sequence[Sequence[str | float]],
    B: Sequence[Sequence[str | float]],
    C: Sequence[Sequence[str | float]],
    state_names: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str],
    param_units: Mapping[str, str] | None = None,
    output_units: Sequence[str] = (),
    input_units: Sequence[str] = (),
    output_quantities: Sequence[str] = (),
    input_quantities: Sequence[str] = (),
) -> SymbolicPlant:
    """Build a :class:`SymbolicPlant` from matrices of expression strings (problem file ``[plant]``).

    Shapes are checked: A square (n,n), B (n,m), C (p,n), with p = len(output_names). Units and
    quantities are optional (see :class:`SymbolicPlant`).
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
    return _make(
        name, [symbols[k] for k in param_names], As, Bs, Cs, state_names, input_names, output_names,
        param_units=dict(param_units or {}), output_units=tuple(output_units), input_units=tuple(input_units),
        output_quantities=tuple(output_quantities), input_quantities=tuple(input_quantities),
    )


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
_QUARTER_CAR_UNITS = {"m_c": "kg", "m_w": "kg", "c_c": "N/m", "c_w": "N/m", "d_c": "N s/m"}


def _quantity(output: str) -> str:
    """Physical quantity of a builder output, read off its name (one rule for every builder)."""
    if output.startswith(("pitch_", "roll_")):
        kind = output.split("_", 1)[1]
        return {"angle": "angle", "rate": "angular_velocity", "acceleration": "angular_acceleration"}[kind]
    for word in ("acceleration", "velocity"):
        if word in output:
            return word
    return "displacement"  # displacements and suspension deflections


def builder_signal_unit(name: str) -> str | None:
    """The unit of a signal named as the builders name theirs (an output of :data:`QUARTER_CAR_OUTPUTS`,
    :data:`HALF_CAR_OUTPUTS`, :data:`FULL_CAR_OUTPUTS`, or a post's displacement ``x_0``, ``x_0f``, ``x_0fl``,
    ...), by the one rule the builders use; None for any other name (its unit is not known)."""
    if name in QUARTER_CAR_OUTPUTS or name in HALF_CAR_OUTPUTS or name in FULL_CAR_OUTPUTS:
        return QUANTITY_UNITS[_quantity(name)]
    if name == "x_0" or name in {f"x_0{c}" for c in _HALF_CORNERS + _FULL_CORNERS}:
        return "m"
    return None


def _units_of(outputs, inputs, params) -> dict:
    oq = tuple(_quantity(o) for o in outputs)
    return {
        "param_units": dict(params),
        "output_units": tuple(QUANTITY_UNITS[q] for q in oq),
        "output_quantities": oq,
        "input_units": tuple("m" for _ in inputs),
        "input_quantities": tuple("displacement" for _ in inputs),
    }


def _choose_outputs(builder, rows, allowed, outputs, feedthrough):
    outputs = tuple(outputs)
    bad = [o for o in outputs if o not in rows and o not in feedthrough]
    if bad or not outputs:
        raise ProblemError(f"{builder}: unknown outputs {bad or '(none given)'}; choose from {list(allowed)}")
    direct = [o for o in outputs if o in feedthrough]
    if direct:
        raise ProblemError(
            f"{builder}: {direct} have a direct feed-through from the base displacement (D != 0), which the method "
            f"(y = Cx, relative degree one) does not allow; use the wheel velocities instead"
        )
    dup = sorted({o for o in outputs if outputs.count(o) > 1})
    if dup:
        raise ProblemError(f"{builder}: outputs {dup} are named more than once; name each output once")
    return outputs


def quarter_car(*, outputs: Sequence[str] = ("body_velocity", "body_acceleration")) -> SymbolicPlant:
    """Quarter car on a test platform (docs/paper.md, "The example").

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
        "suspension_deflection": ca.horzcat(1, -1, 0, 0),
    }
    outputs = _choose_outputs("quarter_car", rows, QUARTER_CAR_OUTPUTS, outputs, ("wheel_acceleration",))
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
        **_units_of(outputs, ("x_0",), _QUARTER_CAR_UNITS),
    )


# ------------------------------------------------------------------------------------ half and full car

_HALF_CORNERS = ("f", "r")
_FULL_CORNERS = ("fl", "fr", "rl", "rr")
_CORNER_PARAMS = ("c_c", "d_c", "m_w", "c_w")  # suspension stiffness, damping, wheel mass, tyre stiffness
_CORNER_UNITS = {"c_c": "N/m", "d_c": "N s/m", "m_w": "kg", "c_w": "N/m"}

HALF_CAR_PARAMS = ("m_c", "I_p", "a_f", "a_r") + tuple(f"{p}{c}" for c in _HALF_CORNERS for p in _CORNER_PARAMS)
FULL_CAR_PARAMS = ("m_c", "I_p", "I_r", "a_f", "a_r", "t_f", "t_r") + tuple(
    f"{p}{c}" for c in _FULL_CORNERS for p in _CORNER_PARAMS
)
_BODY_UNITS = {"m_c": "kg", "I_p": "kg m^2", "I_r": "kg m^2", "a_f": "m", "a_r": "m", "t_f": "m", "t_r": "m"}


def _corner_outputs(corners):
    return tuple(
        f"{kind}_{c}"
        for c in corners
        for kind in (
            "body_displacement", "body_velocity", "body_acceleration",
            "wheel_displacement", "wheel_velocity", "wheel_acceleration", "suspension_deflection",
        )
    )


_BODY_OUTPUTS = ("heave_displacement", "heave_velocity", "heave_acceleration",
                 "pitch_angle", "pitch_rate", "pitch_acceleration")
_ROLL_OUTPUTS = ("roll_angle", "roll_rate", "roll_acceleration")
HALF_CAR_OUTPUTS = _BODY_OUTPUTS + _corner_outputs(_HALF_CORNERS)
FULL_CAR_OUTPUTS = _BODY_OUTPUTS + _ROLL_OUTPUTS + _corner_outputs(_FULL_CORNERS)


def _vehicle(name, s, body_dofs, inertias, G, corners, outputs, allowed):
    """Assemble ``ẋ = A x + B u`` of a rigid body on ``len(corners)`` suspended wheels, each on a post.

    ``q = [body dofs; x_w per corner]`` (m and rad), ``x = [q; q̇]``, ``u`` = post displacements (m).
    ``G`` (corners x body dofs, SX) maps body coordinates to the vertical displacement of the body point
    above each wheel, ``x_b = G q_b``. Forces on the body: ``Gᵀ f`` with the suspension force
    ``f_i = -c_ci (x_bi - x_wi) - d_ci (ẋ_bi - ẋ_wi)``; on wheel i: ``-f_i - c_wi (x_wi - u_i)``.
    Hence ``K = [[Gᵀ K_c G, -Gᵀ K_c], [-K_c G, K_c + K_w]]``, ``D`` likewise with ``D_c``, input matrix
    ``[0; K_w]``, ``M = diag(inertias, m_w)``.
    """
    nb, nw = len(body_dofs), len(corners)
    nq = nb + nw
    kc = [s[f"c_c{c}"] for c in corners]
    dc = [s[f"d_c{c}"] for c in corners]
    mw = [s[f"m_w{c}"] for c in corners]
    kw = [s[f"c_w{c}"] for c in corners]
    K = ca.SX.zeros(nq, nq)
    D = ca.SX.zeros(nq, nq)
    for i in range(nw):
        # suspension i between body point G[i, :] q_b and wheel i: a spring-damper on the coordinate
        # difference e_i = G[i] q_b - x_wi, energy 1/2 c e_i^2 -> stiffness c (g gᵀ) with g = [G[i]; -e_i]
        g = ca.SX.zeros(nq, 1)
        for j in range(nb):
            g[j] = G[i, j]
        g[nb + i] = -1
        K += kc[i] * (g @ g.T)
        D += dc[i] * (g @ g.T)
        K[nb + i, nb + i] += kw[i]
    Bq = ca.SX.zeros(nq, nw)
    for i in range(nw):
        Bq[nb + i, i] = kw[i]
    mass = list(inertias) + mw
    Minv = ca.diag(ca.vertcat(*[1 / mm for mm in mass]))
    A = ca.SX.zeros(2 * nq, 2 * nq)
    A[:nq, nq:] = ca.SX.eye(nq)
    A[nq:, :nq] = -Minv @ K
    A[nq:, nq:] = -Minv @ D
    B = ca.SX.zeros(2 * nq, nw)
    B[nq:, :] = Minv @ Bq
    A = ca.simplify(A)
    B = ca.simplify(B)

    def pos(j):
        r = ca.SX.zeros(1, 2 * nq)
        r[j] = 1
        return r

    def vel(j):
        r = ca.SX.zeros(1, 2 * nq)
        r[nq + j] = 1
        return r

    def acc(j):
        return A[nq + j, :]

    rows = {}
    body_names = {"heave": 0, "pitch": 1, "roll": 2}
    for word, j in body_names.items():
        if j >= nb:
            continue
        if word == "heave":
            rows["heave_displacement"], rows["heave_velocity"], rows["heave_acceleration"] = pos(j), vel(j), acc(j)
        else:
            rows[f"{word}_angle"], rows[f"{word}_rate"], rows[f"{word}_acceleration"] = pos(j), vel(j), acc(j)
    for i, c in enumerate(corners):
        gb_pos = ca.SX.zeros(1, 2 * nq)
        gb_vel = ca.SX.zeros(1, 2 * nq)
        for j in range(nb):
            gb_pos[j] = G[i, j]
            gb_vel[nq + j] = G[i, j]
        rows[f"body_displacement_{c}"] = gb_pos
        rows[f"body_velocity_{c}"] = gb_vel
        rows[f"body_acceleration_{c}"] = ca.simplify(G[i, :] @ A[nq : nq + nb, :])
        rows[f"wheel_displacement_{c}"] = pos(nb + i)
        rows[f"wheel_velocity_{c}"] = vel(nb + i)
        rows[f"suspension_deflection_{c}"] = gb_pos - pos(nb + i)
    feedthrough = tuple(f"wheel_acceleration_{c}" for c in corners)
    outputs = _choose_outputs(name, rows, allowed, outputs, feedthrough)
    C = ca.vertcat(*[rows[o] for o in outputs])
    wheel_states = tuple(f"x_w{c}" for c in corners)
    q_names = tuple(body_dofs) + wheel_states
    state_names = q_names + tuple(f"{nm}dot" if not nm.startswith("x_") else f"xdot_{nm[2:]}" for nm in q_names)
    input_names = tuple(f"x_0{c}" for c in corners)
    params = [k for k in (HALF_CAR_PARAMS if name == "half_car" else FULL_CAR_PARAMS)]
    units = {k: (_BODY_UNITS[k] if k in _BODY_UNITS else _CORNER_UNITS[k[:3]]) for k in params}
    return _make(name, [s[k] for k in params], A, B, C, state_names, input_names, outputs,
                 **_units_of(outputs, input_names, units))


def half_car(
    *, outputs: Sequence[str] = ("heave_velocity", "heave_acceleration", "pitch_rate", "pitch_acceleration")
) -> SymbolicPlant:
    """Half car (pitch plane) on a two-post rig: heave, pitch, front and rear wheel.

    Axes as ISO 8855 (x forward, z up): heave ``x_c`` (m) upwards, pitch ``θ`` (rad) positive nose down,
    so the body point above the front axle (``a_f`` ahead of the centre of mass) moves by ``x_c - a_f θ``
    and the one above the rear axle (``a_r`` behind it) by ``x_c + a_r θ``. Each axle has a suspension
    (stiffness ``c_c*``, damping ``d_c*``) to a wheel (mass ``m_w*``) on a tyre (stiffness ``c_w*``) standing
    on a post whose displacement is the drive; ``*`` is ``f`` or ``r`` (the axle's two corners lumped).

    State ``x = [x_c, θ, x_wf, x_wr, ẋ_c, θ̇, ẋ_wf, ẋ_wr]``, input ``u = [x_0f, x_0r]`` (m), parameters
    :data:`HALF_CAR_PARAMS`: ``m_c`` (kg), ``I_p`` (kg m²), ``a_f, a_r`` (m), ``c_cf, c_cr`` (N/m),
    ``d_cf, d_cr`` (N s/m), ``m_wf, m_wr`` (kg), ``c_wf, c_wr`` (N/m). Equations: :func:`_vehicle`.

    Outputs by name from :data:`HALF_CAR_OUTPUTS` (heave, pitch, and per axle ``_f``/``_r`` the body point,
    wheel and suspension deflection ``x_b - x_w``); ``wheel_acceleration_*`` is refused (it has a feed-through
    from the post, D != 0). The default, heave and pitch rate and acceleration, has two invariant zeros at
    z = 1 after sampling (constant post offsets move nothing that is measured).
    """
    s = {k: ca.SX.sym(k) for k in HALF_CAR_PARAMS}
    G = ca.SX.zeros(2, 2)
    G[0, 0], G[0, 1] = 1, -s["a_f"]
    G[1, 0], G[1, 1] = 1, s["a_r"]
    return _vehicle("half_car", s, ("x_c", "theta"), (s["m_c"], s["I_p"]), G, _HALF_CORNERS, outputs,
                    HALF_CAR_OUTPUTS)


def full_car(
    *,
    outputs: Sequence[str] = (
        "heave_velocity", "heave_acceleration", "pitch_rate", "pitch_acceleration", "roll_rate", "roll_acceleration",
        "wheel_velocity_fl",
    ),
) -> SymbolicPlant:
    """Full car on a four-poster: heave, pitch, roll and four wheels, one post under each tyre.

    Axes as ISO 8855 (x forward, y left, z up): heave ``x_c`` (m), pitch ``θ`` (rad, nose down), roll
    ``φ`` (rad, left side up). The body point above corner ``i`` at ``(x_i, y_i)`` moves by
    ``x_c - x_i θ + y_i φ`` with ``x = a_f`` (front) or ``-a_r`` (rear) and ``y = t_f, -t_f`` (front left,
    front right) or ``t_r, -t_r`` (rear): ``t_*`` are half track widths. Corners in the order
    ``fl, fr, rl, rr``, each with its own suspension (``c_c*``, ``d_c*``), wheel (``m_w*``) and tyre (``c_w*``).

    State ``x = [x_c, θ, φ, x_wfl, x_wfr, x_wrl, x_wrr, then their rates]`` (14), input
    ``u = [x_0fl, x_0fr, x_0rl, x_0rr]`` (m), parameters :data:`FULL_CAR_PARAMS` (units as
    :func:`half_car`, plus ``I_r`` in kg m² and ``t_f, t_r`` in m). Outputs by name from
    :data:`FULL_CAR_OUTPUTS`. The default is heave, pitch and roll rate and acceleration and one wheel
    velocity (p = 7): body outputs alone barely see the warp combination of the posts (``fl - fr - rl + rr``
    twists the body only through the difference of front and rear roll stiffness), so ``C B`` is nearly
    rank deficient and the sampled model gets an unstable zero; one wheel velocity sees the warp within one
    sample. All four wheel velocities (p = 10) make ``C̃ = I``: the surface becomes a state feedback of
    high gain on the wheels that a 10 % spread of tyre stiffness and wheel mass destabilises. With only
    velocity/acceleration outputs the sampled model has four invariant zeros at z = 1 (constant post
    offsets are not measured).
    """
    s = {k: ca.SX.sym(k) for k in FULL_CAR_PARAMS}
    G = ca.SX.zeros(4, 3)
    pos = {"fl": (s["a_f"], s["t_f"]), "fr": (s["a_f"], -s["t_f"]), "rl": (-s["a_r"], s["t_r"]),
           "rr": (-s["a_r"], -s["t_r"])}
    for i, c in enumerate(_FULL_CORNERS):
        x, y = pos[c]
        G[i, 0], G[i, 1], G[i, 2] = 1, -x, y
    return _vehicle("full_car", s, ("x_c", "theta", "phi"), (s["m_c"], s["I_p"], s["I_r"]), G, _FULL_CORNERS,
                    outputs, FULL_CAR_OUTPUTS)


BUILDERS = {"quarter_car": quarter_car, "half_car": half_car, "full_car": full_car}


# ------------------------------------------------------------------------------------------ actuators

#: the two parameters of the servo and their units
_SERVO_PARAMS = {"f_act": "Hz", "zeta_act": "-"}


def _drive_suffixes(sp: SymbolicPlant) -> tuple:
    """Per-drive name suffix of a builder's inputs: ``x_0fl -> "fl"`` (one drive: ``""``)."""
    if sp.m == 1:
        return ("",)
    return tuple(nm[len("x_0"):] if nm.startswith("x_0") else nm for nm in sp.input_names)


def actuator_parameters(sp: SymbolicPlant, *, per_drive: bool) -> tuple:
    """Names of the servo parameters :func:`with_actuator` adds to ``sp``, in order.

    Shared (``per_drive`` False): ``("f_act", "zeta_act")``, one pair for all drives. Per drive: ``f_act_<d>``,
    ``zeta_act_<d>`` for each drive suffix ``d`` of the inputs (``fl, fr, rl, rr`` on the full car, ``f, r``
    on the half car); a plant with one drive has only the shared pair.
    """
    if not per_drive:
        return tuple(_SERVO_PARAMS)
    if sp.m == 1:
        raise ProblemError(f"[plant].actuator_parameters = 'per_drive': plant {sp.name!r} has one drive; use "
                           f"'shared' (parameters f_act, zeta_act)")
    return tuple(f"{k}_{d}" for d in _drive_suffixes(sp) for k in _SERVO_PARAMS)


def actuator_outputs(sp: SymbolicPlant) -> tuple:
    """Outputs a servo adds to a plant: ``actuator_displacement`` and ``actuator_velocity`` of each drive (with
    the drive's suffix on a multi-drive plant, e.g. ``actuator_velocity_fl``): the servo's own transducers
    (an LVDT, and its derivative or a velocity transducer) that every servo-hydraulic actuator has."""
    return tuple(f"actuator_{w}{'_' + d if d else ''}" for d in _drive_suffixes(sp) for w in ("displacement",
                                                                                              "velocity"))


def with_actuator(sp: SymbolicPlant, *, per_drive: bool = False, outputs: Sequence[str] | None = None
                  ) -> SymbolicPlant:
    """``sp`` with a second-order displacement servo in front of each drive (``[plant] actuator = "servo"``).

    Drive i is now the *command* ``u_i`` of a servo whose displacement ``x_ai`` is the base displacement the
    plant had as input::

        ẍ_ai = ω_i² (u_i − x_ai) − 2 ζ_i ω_i ẋ_ai,     ω_i = 2π f_act,i

    (the closed displacement loop of a servo-hydraulic actuator, unit DC gain, bandwidth ≈ f_act for
    ζ ≈ 0.7). With ``x = [x_plant; x_a1, ẋ_a1, x_a2, ẋ_a2, ...]``::

        A = [[A_p, B_p E], [0, blkdiag(A_a,i)]],   A_a,i = [[0, 1], [−ω_i², −2ζ_i ω_i]],
        B = [0; blkdiag([0; ω_i²])],              C = [C_p, 0],

    with ``E`` picking the positions ``x_ai``. Every output of the plant is a function of its own state, so C
    gets zero columns. ``outputs`` (default: the plant's) may also name :func:`actuator_outputs`, the servo's
    displacement and velocity (relative degree 2 and 1 from the command). Parameters: those of ``sp`` followed
    by :func:`actuator_parameters` (Hz, dimensionless).

    Each drive adds two poles at ``ω_i (−ζ_i ± j√(1−ζ_i²))`` and raises the relative degree of every output of
    the plant by two (quarter car: body acceleration 1 -> 3, body velocity 2 -> 4); what that does to the
    sliding surface is in :mod:`studio.smc`, "The actuator".
    """
    names = tuple(sp.param_names) + actuator_parameters(sp, per_drive=per_drive)
    clash = sorted(set(sp.param_names) & set(names[len(sp.param_names):]))
    if clash:
        raise ProblemError(f"plant {sp.name!r} already has parameters {clash}; the servo cannot add them")
    syms = [ca.SX.sym(k) for k in names]
    theta_p = ca.vertcat(*syms[: len(sp.param_names)]) if sp.param_names else ca.SX(0, 1)
    Ap, Bp, Cp = sp.A_fun(theta_p), sp.B_fun(theta_p), sp.C_fun(theta_p)
    n, m, p = sp.n, sp.m, sp.p
    act = dict(zip(names[len(sp.param_names):], syms[len(sp.param_names):]))
    A = ca.SX.zeros(n + 2 * m, n + 2 * m)
    B = ca.SX.zeros(n + 2 * m, m)
    A[:n, :n] = Ap
    for i, d in enumerate(_drive_suffixes(sp) if per_drive else ("",) * m):
        tail = f"_{d}" if d else ""
        w = 2 * math.pi * act[f"f_act{tail}"]
        z = act[f"zeta_act{tail}"]
        j = n + 2 * i
        A[:n, j] = Bp[:, i]
        A[j, j + 1] = 1
        A[j + 1, j], A[j + 1, j + 1] = -w * w, -2 * z * w
        B[j + 1, i] = w * w
    sfx = _drive_suffixes(sp)
    rows = {o: ca.horzcat(Cp[i, :], ca.SX.zeros(1, 2 * m)) for i, o in enumerate(sp.output_names)}
    for i, d in enumerate(sfx):
        tail = f"_{d}" if d else ""
        for w, j in (("displacement", n + 2 * i), ("velocity", n + 2 * i + 1)):
            r = ca.SX.zeros(1, n + 2 * m)
            r[j] = 1
            rows[f"actuator_{w}{tail}"] = r
    outputs = tuple(sp.output_names) if outputs is None else tuple(outputs)
    bad = [o for o in outputs if o not in rows]
    if bad or not outputs:
        raise ProblemError(f"{sp.name} with a servo: unknown outputs {bad or '(none given)'}; the plant's outputs "
                           f"{list(sp.output_names)} and the servo's {list(actuator_outputs(sp))} are available")
    C = ca.vertcat(*[rows[o] for o in outputs])
    quantities = dict(zip(sp.output_names, sp.output_quantities or ("other",) * p))
    units = dict(zip(sp.output_names, sp.output_units or ("",) * p))
    for o in actuator_outputs(sp):
        quantities[o] = "velocity" if "_velocity" in o else "displacement"
        units[o] = QUANTITY_UNITS[quantities[o]]
    states = tuple(sp.state_names) + tuple(nm for d in sfx for nm in (f"x_a{d}", f"xdot_a{d}"))
    punits = dict(sp.param_units) | {k: ("Hz" if k.startswith("f_act") else "-") for k in act}
    known = bool(sp.output_quantities)
    # the drives keep their names: each is now the command of its servo (the commanded base displacement, m)
    return _make(sp.name, syms, ca.simplify(A), ca.simplify(B), C, states, sp.input_names, outputs,
                 param_units=punits, output_units=tuple(units[o] for o in outputs) if known else (),
                 input_units=sp.input_units, input_quantities=sp.input_quantities,
                 output_quantities=tuple(quantities[o] for o in outputs) if known else ())


def _signal_units(spec) -> dict:
    """Quantities and units of a matrix-form plant's signals from its ``[plant]`` section (a unit defaults to
    the SI unit of the quantity)."""
    out = {}
    for side in ("output", "input"):
        q = getattr(spec, f"{side}_quantities")
        u = getattr(spec, f"{side}_units")
        if q is not None:
            bad = [x for x in q if x not in QUANTITIES]
            if bad:
                raise ProblemError(f"[plant].{side}_quantities has {bad}; choose from {list(QUANTITIES)}")
            out[f"{side}_quantities"] = tuple(q)
            if u is None:
                u = tuple(QUANTITY_UNITS[x] for x in q)
        if u is not None:
            out[f"{side}_units"] = tuple(u)
    return out


def symbolic_plant(spec: PlantSpec, parameters: ParameterSpec, *, name: str = "plant") -> SymbolicPlant:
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
    if spec.discrete is not None:
        d = spec.discrete
        return plant_from_discrete(name=name, A=d["A"], B=d["B"], C=d["C"], D=d.get("D"), Ts=spec.ts,
                                   state_names=spec.states, input_names=spec.inputs, output_names=spec.outputs,
                                   **_signal_units(spec))
    if spec.builder is not None:
        if spec.builder not in BUILDERS:
            raise ProblemError(f"[plant].builder {spec.builder!r} is unknown; available builders: {sorted(BUILDERS)}")
        if getattr(spec, "actuator", "ideal") == "servo":
            own = [o for o in spec.outputs if not o.startswith("actuator_")]
            sp = BUILDERS[spec.builder](**({"outputs": own} if own else {}))
            sp = with_actuator(sp, per_drive=spec.actuator_parameters == "per_drive", outputs=spec.outputs)
        else:
            sp = BUILDERS[spec.builder](outputs=spec.outputs)
    else:
        sp = plant_from_matrices(
            name=name, param_names=list(parameters.model), A=[list(r) for r in spec.A],
            B=[list(r) for r in spec.B], C=[list(r) for r in spec.C], state_names=spec.states,
            input_names=spec.inputs, output_names=spec.outputs, param_units=dict(parameters.units) or None,
            **_signal_units(spec),
        )
    if spec.delay_samples:
        sp = replace(sp, delay_samples=spec.delay_samples)
    missing = [k for k in sp.param_names if k not in parameters.model]
    if missing:
        act = [k for k in missing if k.startswith(("f_act", "zeta_act"))]
        hint = (f" (the servo actuator's bandwidth in Hz and damping ratio: give {act} in [parameters.model] and "
                f"[parameters.system])" if act else "")
        raise ProblemError(f"[parameters.model] is missing {missing}, which plant {sp.name!r} needs{hint}")
    unused = [k for k in parameters.model if k not in sp.param_names]
    if unused and spec.builder is not None:
        act = [k for k in unused if k.startswith(("f_act", "zeta_act"))]
        hint = ("; the servo's parameters need [plant] actuator = 'servo' (per-drive names such as f_act_fl also "
                "actuator_parameters = 'per_drive')" if act else "")
        raise ProblemError(
            f"[parameters.model] has {unused}, which plant {sp.name!r} does not use; its parameters are "
            f"{list(sp.param_names)}{hint}"
        )
    return sp


def contact_points(builder: str | None, m: int, params: Mapping[str, float], *, wheelbase: float | None = None,
                   track: float | None = None) -> tuple[tuple[float, float], ...]:
    """Road contact point of each drive, ``[(x, y), ...]`` in m (x behind the front axle, y to the left), in the
    order of the builder's inputs: what a multi-track road target needs (:func:`studio.signals.iso8608_tracks`).

    One drive: ``[(0, 0)]``. ``half_car``: front and rear axle, wheelbase ``a_f + a_r``. ``full_car``: fl, fr,
    rl, rr at half tracks ``t_f``, ``t_r``. ``wheelbase`` / ``track`` (m) override the parameters. Any other
    multi-drive plant needs the positions given (``[target] positions``).
    """
    if m == 1 and wheelbase is None and track is None:
        return ((0.0, 0.0),)
    if builder == "half_car":
        if track is not None:
            raise ProblemError("[target].track: the half car has one track (two posts in line); remove it")
        L = float(wheelbase) if wheelbase is not None else float(params["a_f"]) + float(params["a_r"])
        return ((0.0, 0.0), (L, 0.0))
    if builder == "full_car":
        L = float(wheelbase) if wheelbase is not None else float(params["a_f"]) + float(params["a_r"])
        tf = tr = None if track is None else 0.5 * float(track)
        tf = float(params["t_f"]) if tf is None else tf
        tr = float(params["t_r"]) if tr is None else tr
        return ((0.0, tf), (0.0, -tf), (L, tr), (L, -tr))
    raise ProblemError(
        f"the plant has {m} drives but no built-in geometry; give [target] positions = [[x, y], ...] (m: x behind "
        f"the front axle, y to the left), one pair per drive"
    )


def plant_from_discrete(*, name: str, A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None = None,
                        Ts: float, state_names: Sequence[str] | None = None,
                        input_names: Sequence[str] | None = None, output_names: Sequence[str],
                        **units: Sequence[str] | Mapping[str, str]) -> SymbolicPlant:
    """A plant given as discrete-time matrices (``[plant.discrete]``, e.g. what ``studio identify`` writes),
    as the continuous-time model whose exact zero-order hold it is.

    ``[[A, B], [0, I]] = expm([[A_c, B_c], [0, 0]] Ts)`` is inverted by the principal matrix logarithm
    (Higham's inverse scaling and squaring, ``scipy.linalg.logm``), so that every stage that samples a
    continuous model (verification, rig nonlinear terms, the certificate's cover) reproduces the given
    discrete matrices (checked to 1e-9 relative). The plant has no parameters. Refused with a clear error
    when D is not zero (the method needs y = C x) or when the model has no real continuous-time equivalent
    (an eigenvalue of A on the closed negative real axis, as a sampled plant never has).
    """
    import scipy.linalg as sla

    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    n = A.shape[0] if A.ndim == 2 else -1
    if A.ndim != 2 or A.shape != (n, n) or B.ndim != 2 or B.shape[0] != n or C.ndim != 2 or C.shape[1] != n:
        raise DimensionError(f"[plant.discrete]: A {A.shape}, B {B.shape}, C {C.shape} do not fit: need A (n, n), "
                             f"B (n, m), C (p, n)")
    m, p = B.shape[1], C.shape[0]
    if D is not None:
        D = np.asarray(D, dtype=float)
        if D.shape != (p, m):
            raise DimensionError(f"[plant.discrete].D has shape {D.shape}, expected ({p}, {m})")
        if np.any(D != 0):
            raise StructureError("[plant.discrete].D is not zero: the method needs y = C x (relative degree one); "
                                 "identify the model with feedthrough = 'zero' or measure outputs without feed-through")
    if not (np.isfinite(A).all() and np.isfinite(B).all() and np.isfinite(C).all()):
        raise ProblemError("[plant.discrete] has NaN or inf entries")
    Ts = float(Ts)
    lam = np.linalg.eigvals(A)
    bad = lam[(np.abs(lam.imag) <= 1e-12 * np.maximum(1.0, np.abs(lam))) & (lam.real <= 0)]
    if bad.size:
        raise StructureError(
            f"[plant.discrete].A has eigenvalue(s) {np.round(bad.real, 6).tolist()} on the closed negative real "
            f"axis: no real continuous-time model samples to it, so the rig verification and the certificate, "
            f"which work in continuous time, cannot use it; a ZOH-sampled plant never has such eigenvalues"
        )
    E = np.zeros((n + m, n + m))
    E[:n, :n], E[:n, n:], E[n:, n:] = A, B, np.eye(m)
    with np.errstate(all="ignore"):
        Mc = sla.logm(E) / Ts
    if np.iscomplexobj(Mc):
        if np.abs(Mc.imag).max() > 1e-9 * max(1.0, np.abs(Mc.real).max()):
            raise StructureError("[plant.discrete]: the matrix logarithm of the model is not real; no real "
                                 "continuous-time model samples to it")
        Mc = Mc.real
    back = sla.expm(Mc * Ts)
    if np.abs(back - E).max() > 1e-9 * max(1.0, np.abs(E).max()) or np.abs(Mc[n:]).max() > 1e-8 * max(
            1.0, np.abs(Mc).max()):
        raise StructureError("[plant.discrete]: no continuous-time model reproduces these matrices by ZOH to 1e-9; "
                             "check that they are a sampled model at ts")
    Ac, Bc = Mc[:n, :n], Mc[:n, n:]
    state_names = tuple(state_names) if state_names else tuple(f"x{i}" for i in range(n))
    input_names = tuple(input_names) if input_names else tuple(f"u{i}" for i in range(m))
    if len(state_names) != n or len(input_names) != m or len(output_names) != p:
        raise DimensionError(f"[plant]: {len(state_names)} state, {len(input_names)} input and {len(output_names)} "
                             f"output names for a model with n = {n}, m = {m}, p = {p}")
    return _make(name, [], ca.SX(ca.DM(Ac)), ca.SX(ca.DM(Bc)), ca.SX(ca.DM(C)), state_names, input_names,
                 tuple(output_names), **units)


def refuse_delay(sp: SymbolicPlant, what: str) -> None:
    """Refuse a plant with a computation delay in a stage that samples the continuous model itself (the
    box certificate, its affine lift and checker): there the delay's shift states are not modelled yet."""
    k = getattr(sp, "delay_samples", 0)
    if k:
        raise ProblemError(f"{what} does not model the computation delay yet ([plant] delay_samples = {k}); "
                           f"certify the loop without it (delay_samples = 0); the sampled plant of `studio run` (its "
                           f"feed-forward and verifier) includes it")


#: builders whose every parameter is a physical magnitude that must be positive (masses, inertias,
#: stiffnesses, dampings, lengths)
POSITIVE_PARAMETERS = {"quarter_car": QUARTER_CAR_PARAMS, "half_car": HALF_CAR_PARAMS, "full_car": FULL_CAR_PARAMS}


def check_physical(sp: SymbolicPlant, params: Mapping[str, float], *, where: str) -> None:
    """Refuse parameter values that make no physical specimen, before any stage uses them.

    A builder's masses, inertias, stiffnesses, dampings and lengths must be positive; every plant's
    continuous model must have finite entries and no growing mode (a specimen on a rig is a passive
    structure: an eigenvalue with positive real part means a sign or a value is wrong).
    """
    servo = tuple(k for k in sp.param_names if k.startswith(("f_act", "zeta_act")))
    for k in POSITIVE_PARAMETERS.get(sp.name, ()) + servo:
        v = float(params[k])
        if not v > 0:
            unit = dict(sp.param_units).get(k, "")
            raise ProblemError(f"{where}.{k} = {v:g}{(' ' + unit) if unit else ''}: {sp.name} needs it positive "
                               f"(a mass, inertia, stiffness, damping, length, actuator bandwidth or damping "
                               f"ratio); fix the value")
    Ac, _, _ = sp.matrices(params)
    lam = np.linalg.eigvals(Ac)
    scale = max(1.0, float(np.abs(lam).max()))
    grow = lam[lam.real > 1e-9 * scale]
    if grow.size:
        z = grow[np.argmax(grow.real)]
        raise ProblemError(f"{where}: the continuous model of plant {sp.name!r} has a growing mode (eigenvalue "
                           f"{z.real:.4g}{z.imag:+.4g}j); a specimen on a rig is passive: check the signs and values "
                           f"of the matrix entries and parameters")
