"""Stage *discretize*: exact zero-order-hold sampling of a symbolic plant (NumPy from here on).

``A_d = e^{A_c Ts}``, ``B_d = ∫_0^Ts e^{A_c τ} dτ B_c``, both read off ``expm([[A_c, B_c], [0, 0]] Ts)``
(methods.md §4.4, ecosystem.md: ``scipy.linalg.expm`` of the augmented matrix is the reference; the CasADi
wheel has no working ``expm``). ``C_d = C``, ``D = 0``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from .errors import DimensionError, ProblemError, check_shape

__all__ = ["DiscretePlant", "zoh", "discretize", "readonly"]


def readonly(a, dtype=float) -> np.ndarray:
    """A read-only float copy of ``a`` (stage outputs are immutable, architecture.md rule 1)."""
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class DiscretePlant:
    """Discrete-time plant ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` (paper (1)).

    Attributes
    ----------
    A : (n, n) array
    B : (n, m) array
    C : (p, n) array
    D : (p, m) array (zero for the sampled models of this package)
    Ts : float
        Sampling time in seconds.
    params : mapping
        Parameter values the model was sampled at.
    state_names, input_names, output_names : tuple of str
    method : str
        How it was sampled (``"zoh"``) or where it came from (``"identified"``).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ts: float
    params: Mapping[str, float] = field(default_factory=dict)
    state_names: tuple = ()
    input_names: tuple = ()
    output_names: tuple = ()
    method: str = "zoh"

    def __post_init__(self):
        A = readonly(self.A)
        n = A.shape[0] if A.ndim == 2 else -1
        check_shape("A", A, (n, n))
        B = readonly(self.B)
        check_shape("B", B, (n, None))
        C = readonly(self.C)
        check_shape("C", C, (None, n))
        D = readonly(np.zeros((C.shape[0], B.shape[1])) if self.D is None else self.D)
        check_shape("D", D, (C.shape[0], B.shape[1]))
        if not (np.isfinite(A).all() and np.isfinite(B).all() and np.isfinite(C).all() and np.isfinite(D).all()):
            raise DimensionError("the plant matrices contain NaN or inf; check the parameters and the model")
        if not (float(self.Ts) > 0):
            raise ProblemError(f"Ts must be a positive number of seconds, got {self.Ts!r}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "D", D)
        object.__setattr__(self, "Ts", float(self.Ts))
        object.__setattr__(self, "params", dict(self.params))
        for nm, size, prefix in (("state_names", n, "x"), ("input_names", B.shape[1], "u"), ("output_names", C.shape[0], "y")):
            names = tuple(getattr(self, nm)) or tuple(f"{prefix}{i}" for i in range(size))
            if len(names) != size:
                raise DimensionError(f"{nm} has {len(names)} names, expected {size}")
            object.__setattr__(self, nm, names)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def p(self) -> int:
        return self.C.shape[0]


def zoh(Ac, Bc, Ts) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH: ``(A_d, B_d)`` from ``expm([[Ac, Bc], [0, 0]] Ts)`` (methods.md §4.4)."""
    Ac = np.asarray(Ac, dtype=float)
    Bc = np.asarray(Bc, dtype=float)
    n = Ac.shape[0]
    check_shape("Ac", Ac, (n, n))
    check_shape("Bc", Bc, (n, None))
    m = Bc.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = Ac
    M[:n, n:] = Bc
    E = sla.expm(M * float(Ts))
    return E[:n, :n].copy(), E[:n, n:].copy()


def discretize(symbolic_plant, params: Mapping[str, float], Ts: float) -> DiscretePlant:
    """Sample a :class:`~studio.plant.SymbolicPlant` at ``params`` with exact ZOH and period ``Ts``."""
    if not (float(Ts) > 0):
        raise ProblemError(f"Ts must be a positive number of seconds, got {Ts!r}")
    Ac, Bc, C = symbolic_plant.matrices(params)
    Ad, Bd = zoh(Ac, Bc, Ts)
    return DiscretePlant(
        A=Ad,
        B=Bd,
        C=C,
        D=np.zeros((C.shape[0], Bd.shape[1])),
        Ts=Ts,
        params={k: float(params[k]) for k in symbolic_plant.param_names},
        state_names=symbolic_plant.state_names,
        input_names=symbolic_plant.input_names,
        output_names=symbolic_plant.output_names,
        method="zoh",
    )
