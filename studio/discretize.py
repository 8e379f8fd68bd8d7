"""Stage *discretize*: exact zero-order-hold sampling of a symbolic plant (NumPy from here on).

``A_d = e^{A_c Ts}``, ``B_d = ∫_0^Ts e^{A_c τ} dτ B_c``, both read off ``expm([[A_c, B_c], [0, 0]] Ts)``
(docs/methods.md §4.4, ecosystem.md: ``scipy.linalg.expm`` of the augmented matrix is the reference; the CasADi
wheel has no working ``expm``). ``C_d = C``, ``D = 0``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from .errors import DimensionError, ProblemError, check_shape

if TYPE_CHECKING:
    import control

    from .plant import SymbolicPlant

__all__ = ["DiscretePlant", "zoh", "delayed", "discretize", "readonly"]


def readonly(a: ArrayLike, dtype: type | np.dtype = float) -> np.ndarray:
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
        sizes = (("state_names", n, "x"), ("input_names", B.shape[1], "u"), ("output_names", C.shape[0], "y"))
        for nm, size, prefix in sizes:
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

    def to_control(self) -> control.StateSpace:
        """This plant as a python-control ``StateSpace`` with ``dt = Ts`` and the state, input and output names.

        python-control is imported here rather than at module level: it takes about a second to import and
        only the interoperation needs it.
        """
        import control

        return control.ss(self.A, self.B, self.C, self.D, self.Ts, states=list(self.state_names),
                          inputs=list(self.input_names), outputs=list(self.output_names))

    @classmethod
    def from_control(cls, sys: control.StateSpace | control.TransferFunction, *,
                     method: str = "control") -> DiscretePlant:
        """A plant from a discrete-time python-control ``StateSpace`` or ``TransferFunction`` (converted).

        ``Ts`` is ``sys.dt``; names of states, inputs and outputs are carried over unless they are
        python-control's generated ones (``x[0]``, ``u[0]``, ``y[0]``, ...), which give this class's
        defaults (``x0``, ``u0``, ``y0``, ...). ``method`` records where the model came from.

        Raises
        ------
        ProblemError
            ``sys`` is not a StateSpace/TransferFunction, is continuous-time (``dt = 0``) or has no
            sampling time (``dt`` True or None), or the transfer function cannot be realised (improper).
        """
        import control

        if not isinstance(sys, (control.StateSpace, control.TransferFunction)):
            raise ProblemError(
                f"DiscretePlant.from_control expects a control.StateSpace or control.TransferFunction, got "
                f"{type(sys).__name__}; build one with control.ss(A, B, C, D, dt) or control.tf(num, den, dt)"
            )
        dt = sys.dt
        if dt is None or isinstance(dt, bool):
            raise ProblemError(
                f"the python-control system has no sampling time (dt = {dt!r}); give it one, e.g. "
                f"control.ss(A, B, C, D, dt=Ts)"
            )
        if dt == 0:
            raise ProblemError(
                "the python-control system is continuous-time (dt = 0); sample it first, e.g. "
                "control.c2d(sys, Ts, method='zoh') or studio.discretize.zoh(Ac, Bc, Ts)"
            )
        if isinstance(sys, control.TransferFunction):
            try:
                sys = control.ss(sys)
            except (ValueError, NotImplementedError, control.ControlMIMONotImplemented) as exc:
                raise ProblemError(f"the transfer function cannot be turned into a state space: {exc}; a "
                                   f"proper transfer function (degree of num <= degree of den) is needed") from None

        def names(labels, prefix):
            labels = tuple(labels)
            generated = all(lab == f"{prefix}[{i}]" for i, lab in enumerate(labels))
            return () if generated else labels

        return cls(A=sys.A, B=sys.B, C=sys.C, D=sys.D, Ts=float(dt),
                   state_names=names(sys.state_labels, "x"), input_names=names(sys.input_labels, "u"),
                   output_names=names(sys.output_labels, "y"), method=method)


def zoh(Ac: ArrayLike, Bc: ArrayLike, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH: ``(A_d, B_d)`` from ``expm([[Ac, Bc], [0, 0]] Ts)`` (docs/methods.md §4.4)."""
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


def delayed(Ad: ArrayLike, Bd: ArrayLike, C: ArrayLike, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sampled plant with a computation delay of ``k`` samples: ``x[t+1] = A_d x[t] + B_d u[t-k]``.

    Exact for a ZOH drive: ``k m`` shift states ``z_j[t] = u[t-j]`` (``j = 1..k``) follow the plant states,
    ``z_1[t+1] = u[t]``, ``z_{j+1}[t+1] = z_j[t]``, and the plant is driven by ``z_k``::

        A = [[A_d, 0, ..., 0, B_d],      B = [0; I; 0; ...; 0],      C = [C, 0]
             [0,   0, ...,    0 ],
             [0,   I, 0, ...  0 ],
             [...        I,   0 ]]

    The delay adds ``k m`` eigenvalues at z = 0 and ``k`` to the relative degree of every output
    (``C B = 0`` for ``k >= 1``: the first Markov parameter is ``C A^k B``). ``k = 0`` returns the plant.
    """
    Ad, Bd, C = (np.asarray(M, dtype=float) for M in (Ad, Bd, C))
    k = int(k)
    if k <= 0:
        return Ad, Bd, C
    n, m = Bd.shape
    N = n + k * m
    A = np.zeros((N, N))
    A[:n, :n] = Ad
    A[:n, N - m:] = Bd
    for j in range(1, k):
        A[n + j * m: n + (j + 1) * m, n + (j - 1) * m: n + j * m] = np.eye(m)
    B = np.zeros((N, m))
    B[n: n + m] = np.eye(m)
    return A, B, np.hstack([C, np.zeros((C.shape[0], k * m))])


def discretize(symbolic_plant: SymbolicPlant, params: Mapping[str, float], Ts: float) -> DiscretePlant:
    """Sample a :class:`~studio.plant.SymbolicPlant` at ``params`` with exact ZOH and period ``Ts``, with the
    plant's computation delay (``delay_samples``, :func:`delayed`) as shift states after the plant's states."""
    if not (float(Ts) > 0):
        raise ProblemError(f"Ts must be a positive number of seconds, got {Ts!r}")
    Ac, Bc, C = symbolic_plant.matrices(params)
    Ad, Bd = zoh(Ac, Bc, Ts)
    Ad, Bd, C = delayed(Ad, Bd, C, getattr(symbolic_plant, "delay_samples", 0))
    return DiscretePlant(
        A=Ad,
        B=Bd,
        C=C,
        D=np.zeros((C.shape[0], Bd.shape[1])),
        Ts=Ts,
        params={k: float(params[k]) for k in symbolic_plant.param_names},
        state_names=getattr(symbolic_plant, "sampled_state_names", symbolic_plant.state_names),
        input_names=symbolic_plant.input_names,
        output_names=symbolic_plant.output_names,
        method="zoh",
    )
