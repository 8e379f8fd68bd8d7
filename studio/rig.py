"""The simulated rig: what a real test rig adds to the linear plant, as ONE value, :class:`Rig`.

A rig has (each optional, docs/methods.md §6):

* :class:`ActuatorLimits` -- stroke limits and a velocity (rate) limit on the total drive ``u_ff + u_fb``;
* :class:`MeasurementNoise` -- seeded white noise on the outputs the controller sees;
* :class:`NonlinearTerms` -- additive nonlinear terms of the continuous plant (e.g. a progressive
  spring), written as CasADi expressions, plus the values of their extra parameters (``k3``), compiled
  to numba through :func:`studio.symbolic.numba_source` and :func:`studio.kernels.compile_casadi`.

The box verifier (:func:`studio.verify.verify_over_box`), the drive-file baseline
(:func:`studio.twr.rig_runner`) and the sweeps all simulate through one :class:`Rig`, built from the
``[verify]`` settings by :func:`rig_from_settings`, so the three cannot disagree on what the rig does.
This module says what the effects are and translates them (:meth:`Rig.simulate`) into the arrays and
compiled functions that :func:`studio.kernels.simulate_loops` applies inside the time loop (the kernels know
no rig type); :func:`zoh_gamma` gives the input matrix through which a nonlinear state term, held over a
sample, enters the sampled plant.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import DimensionError, ProblemError
from .kernels import BatchSimulation, LoopStack, compile_casadi, simulate_loops
from .plant import parse_expression

if TYPE_CHECKING:
    from .plant import SymbolicPlant
    from .problem import VerifySpec

__all__ = [
    "ActuatorLimits",
    "MeasurementNoise",
    "NonlinearTerms",
    "Rig",
    "rig_from_settings",
    "zoh_gamma",
]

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
    def m(self) -> int:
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

    def draw(self, S: int, N: int, *, first_sample: int = 0) -> np.ndarray:
        """Noise of samples ``first_sample .. first_sample+S-1``, shape (S, N, p)."""
        p = self.std.shape[0]
        out = np.empty((S, N, p))
        for s in range(S):
            rng = np.random.default_rng([int(self.seed), first_sample + s])
            out[s] = rng.standard_normal((N, p)) * self.std
        return out


# --------------------------------------------------------------------------------------------------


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

    param_names: tuple[str, ...]
    state: ca.Function | None = None
    output: ca.Function | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "param_names", tuple(self.param_names))
        if self.state is not None and self.state.n_in() != 3:
            raise ProblemError("the nonlinear state term must be a function f(x, u, theta)")
        if self.output is not None and self.output.n_in() != 2:
            raise ProblemError("the nonlinear output term must be a function g(x, theta)")

    @classmethod
    def from_expressions(cls, *, state_names: Sequence[str], input_names: Sequence[str],
                         output_names: Sequence[str], param_names: Sequence[str],
                         state_terms: Mapping[str, ca.SX | str | float] | None = None,
                         output_terms: Mapping[str, ca.SX | str | float] | None = None,
                         parse: Callable[[str, Mapping[str, ca.SX]], ca.SX] | None = None) -> NonlinearTerms:
        """Build from expressions written in the problem file.

        ``state_terms`` maps a state name to an expression (its additive time derivative, in state
        units per second) and ``output_terms`` maps an output name to an additive expression. Entries
        may be CasADi SX expressions in symbols named like the states, inputs and parameters, or
        strings parsed by ``parse(text, symbols) -> SX`` (the problem-file expression parser).
        """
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

    def numba_functions(self) -> tuple[Callable | None, Callable | None]:
        """(state_fun, output_fun) compiled with numba by :func:`studio.kernels.compile_casadi` (``None``
        for an absent term); compiled once per pair of CasADi functions (:func:`_compiled_terms`)."""
        return _compiled_terms(self.state, self.output)

    def theta(self, params: Mapping[str, float]) -> np.ndarray:
        """Values of :attr:`param_names` from a parameter mapping, shape (q,)."""
        missing = [n for n in self.param_names if n not in params]
        if missing:
            raise ProblemError(f"nonlinear terms need parameters {missing}; given {sorted(params)}")
        return np.array([float(params[n]) for n in self.param_names])


@functools.cache
def _compiled_terms(state: ca.Function | None, output: ca.Function | None) -> tuple[Callable | None, Callable | None]:
    """The numba functions of a pair of CasADi terms (a pure function of the two; CasADi functions hash by
    identity, so one pair is compiled once per process)."""
    fs = compile_casadi(state, name="f_nl") if state is not None else None
    gs = compile_casadi(output, name="g_nl") if output is not None else None
    return fs, gs


def zoh_gamma(Ac: ArrayLike, ts: float) -> np.ndarray:
    """``Gamma = int_0^Ts exp(A_c t) dt``, the ZOH input matrix of a term held over one sample.

    Computed exactly as the top-right block of ``expm([[A_c, I], [0, 0]] Ts)``.
    """
    try:
        Ac = np.asarray(Ac, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DimensionError(f"Ac must be a numeric array; got {type(Ac).__name__}") from exc
    if not np.all(np.isfinite(Ac)):
        raise DimensionError("Ac contains NaN or inf; expected finite numbers; replace or remove the bad entries")
    n = Ac.shape[0] if Ac.ndim else 0
    if Ac.shape != (n, n):
        raise DimensionError(f"Ac has shape {Ac.shape}, expected a square matrix")
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = Ac
    M[:n, n:] = np.eye(n)
    return scipy.linalg.expm(M * ts)[:n, n:]


@dataclass(frozen=True)
class Rig:
    """What the simulated rig adds to the linear plant (every field optional: ``Rig()`` is the linear plant).

    Attributes
    ----------
    limits : ActuatorLimits or None
    noise : MeasurementNoise or None
        Its seed seeds the noise of the verifier's points (``rng([seed, sample])``); the baseline's rig
        runs use ``seed * 1000 + run`` (:func:`studio.twr.rig_runner`).
    nonlinear : NonlinearTerms or None
    extra_params : mapping name -> value
        Values of the nonlinear terms' parameters that are not plant parameters (e.g. ``k3``); they
        override a plant parameter of the same name.
    """

    limits: ActuatorLimits | None = None
    noise: MeasurementNoise | None = None
    nonlinear: NonlinearTerms | None = None
    extra_params: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        for name, cls in (("limits", ActuatorLimits), ("noise", MeasurementNoise), ("nonlinear", NonlinearTerms)):
            value = getattr(self, name)
            if value is not None and not isinstance(value, cls):
                raise ProblemError(f"Rig.{name} must be a {cls.__name__} or None; got {type(value).__name__}")
        object.__setattr__(self, "extra_params", {k: float(v) for k, v in dict(self.extra_params).items()})

    @property
    def active(self) -> bool:
        """Whether any effect is present (else the rig is the linear plant and the fast linear path runs)."""
        return self.limits is not None or self.noise is not None or self.nonlinear is not None

    def theta(self, points: Sequence[Mapping[str, float]]) -> np.ndarray | None:
        """Values of the nonlinear terms' parameters at each point, shape (S, q); ``None`` without terms.

        Each point is a full plant parameter set; :attr:`extra_params` are added (and win on a clash).
        """
        if self.nonlinear is None:
            return None
        q = len(self.nonlinear.param_names)
        return np.array([self.nonlinear.theta(dict(pt, **self.extra_params)) for pt in points]).reshape(-1, q)

    def simulate(self, stack: LoopStack, u_ff: ArrayLike, r: ArrayLike, *, ts: float,
                 points: Sequence[Mapping[str, float]] | None = None) -> BatchSimulation:
        """The closed loops of ``stack`` on this rig (:func:`studio.kernels.simulate_loops`).

        Translates the effects into the kernel's arrays and compiled functions: the stroke and rate
        limits, the noise of samples ``0 .. S-1`` (:meth:`MeasurementNoise.draw`), and the nonlinear
        terms with their parameter values at ``points`` (one full plant parameter set per sample of the
        stack; needed with nonlinear terms).
        """
        S, N = stack.S, np.shape(u_ff)[-2]
        kw: dict = {}
        if self.limits is not None:
            if self.limits.m != stack.m:
                raise DimensionError(f"actuator limits are given for {self.limits.m} inputs, the loop has {stack.m}")
            kw.update(u_min=self.limits.u_min, u_max=self.limits.u_max, rate_max=self.limits.rate_max,
                      u_initial=self.limits.u_initial)
        if self.noise is not None:
            if self.noise.std.shape[0] != stack.p:
                raise DimensionError(
                    f"noise std is given for {self.noise.std.shape[0]} outputs, the loop has {stack.p}")
            kw["noise"] = self.noise.draw(S, N)
        if self.nonlinear is not None:
            if points is None or len(points) != S:
                raise DimensionError(
                    f"a rig with nonlinear terms needs the parameter point of each of the {S} loops; got "
                    f"{'none' if points is None else len(points)}")
            state_term, output_term = self.nonlinear.numba_functions()
            kw.update(theta=self.theta(points), state_term=state_term, output_term=output_term)
        return simulate_loops(stack, u_ff, r, ts=ts, **kw)


def rig_from_settings(settings: VerifySpec, plant: SymbolicPlant) -> Rig:
    """The :class:`Rig` of the verifier's settings for a plant.

    Parameters
    ----------
    settings : studio.problem.VerifySpec
        The problem's ``[verify]`` section: noise std per output; stroke limits and rate limit per input
        (``None``: none; a missing side of the stroke is unbounded); ``nonlinear`` a
        :class:`~studio.problem.NonlinearSpec` with ``state`` (state name -> expression), ``output``
        (output name -> expression) and ``parameters`` (name -> value), expressions in the state, input
        and parameter names (parsed by :func:`studio.plant.parse_expression`).
    plant : studio.plant.SymbolicPlant
        Gives the state, input, output and parameter names, and m.
    """
    m = len(plant.input_names)
    limits = None
    if settings.u_min is not None or settings.u_max is not None or settings.rate_max is not None:
        lo = np.full(m, -np.inf) if settings.u_min is None else np.array(settings.u_min)
        hi = np.full(m, np.inf) if settings.u_max is None else np.array(settings.u_max)
        limits = ActuatorLimits(u_min=lo, u_max=hi,
                                rate_max=None if settings.rate_max is None else np.array(settings.rate_max))
    noise = None if settings.noise is None else MeasurementNoise(std=settings.noise, seed=settings.seed)
    nonlinear, extra = None, {}
    if settings.nonlinear is not None:
        nl = settings.nonlinear
        extra = {k: float(v) for k, v in dict(nl.parameters or {}).items()}
        names = list(plant.param_names) + [k for k in extra if k not in plant.param_names]
        if getattr(plant, "delay_samples", 0):
            import re

            texts = [str(e) for tab in (nl.state or {}, nl.output or {}) for e in dict(tab).values()]
            used = sorted({u for u in plant.input_names for t in texts if re.search(rf"\b{re.escape(u)}\b", t)})
            if used:
                raise ProblemError(f"[verify.nonlinear] uses the drive(s) {used}, but the plant has a computation "
                                   f"delay ([plant] delay_samples = {plant.delay_samples}): the drive that reaches the "
                                   f"plant is the delayed one; write the terms in the states")
        nonlinear = NonlinearTerms.from_expressions(
            state_names=getattr(plant, "sampled_state_names", plant.state_names), input_names=plant.input_names,
            output_names=plant.output_names,
            param_names=names, state_terms=dict(nl.state or {}) or None,
            output_terms=dict(nl.output or {}) or None,
            parse=lambda text, symbols: parse_expression(text, symbols, where="[verify.nonlinear]"),
        )
    return Rig(limits=limits, noise=noise, nonlinear=nonlinear, extra_params=extra)
