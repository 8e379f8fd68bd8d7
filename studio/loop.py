"""THE closed-loop builder: plant + controller -> one augmented discrete LTI system.

Used by the simulator, the stability check and the LMI certificates alike, so they cannot disagree
(architecture.md). Interconnection (paper (2), (4))::

    x[k+1]  = A x[k] + B u[k],   y[k] = C x[k]
    e_y[k]  = y[k] - r[k]
    u_fb[k] = Ck xc[k] + Dk e_y[k],   xc[k+1] = Ak xc[k] + Bk e_y[k]
    u[k]    = u_ff[k] + u_fb[k]

State ``χ = [x; xc]``, exogenous input ``w = [u_ff; r]``, outputs ``[y; u; e_y]``.

When an actuator limit acts, the drive applied differs from the commanded ``u`` by the deficit
``Δ = u_applied - u``; the plant sees ``B Δ`` (as an extra feed-forward) and a controller with
anti-windup (``Baw``, docs/methods.md §9) sees ``Baw Δ`` in its states: :attr:`ClosedLoop.Baw` is that
second input, ``[0; Baw]``. Without a deficit the loop is the linear one above, so the state matrix,
the certificate and the spectral radius do not depend on ``Baw``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import DimensionError, check_shape

if TYPE_CHECKING:
    from .smc import Controller

__all__ = ["ClosedLoop", "closed_loop", "closed_loop_matrix", "marginal_modes"]


@dataclass(frozen=True)
class ClosedLoop:
    """Augmented closed loop ``χ[k+1] = A χ + B w``, ``[y; u; e_y] = C χ + D w``, ``w = [u_ff; r]``.

    Attributes
    ----------
    A : (n+nc, n+nc), B : (n+nc, m+p), C : (2p+m, n+nc), D : (2p+m, m+p) arrays
    n, nc, m, p : int
    Baw : (n+nc, m) array or None
        ``[0; Baw]`` of a controller with anti-windup: how the drive deficit ``Δ = u_applied - u``
        enters the controller states (the plant part of Δ enters like ``u_ff``); None without.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    n: int
    nc: int
    m: int
    p: int
    Baw: np.ndarray | None = None

    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A)))) if self.A.size else 0.0


def _parts(A, B, C, controller):
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    n = A.shape[0]
    check_shape("A", A, (n, n))
    check_shape("B", B, (n, None))
    check_shape("C", C, (None, n))
    m, p = B.shape[1], C.shape[0]
    if controller is None:
        return A, B, C, np.zeros((0, 0)), np.zeros((0, p)), np.zeros((m, 0)), np.zeros((m, p))
    Ak, Bk, Ck, Dk = controller.Ak, controller.Bk, controller.Ck, controller.Dk
    if Dk.shape != (m, p):
        raise DimensionError(
            f"the controller maps {Dk.shape[1]} errors to {Dk.shape[0]} drives, the plant has p = {p} outputs "
            f"and m = {m} inputs; design the controller on a model with the same inputs and outputs"
        )
    return A, B, C, Ak, Bk, Ck, Dk


def closed_loop_matrix(A: ArrayLike, B: ArrayLike, C: ArrayLike, controller: Controller | None) -> np.ndarray:
    """State matrix ``[[A + B Dk C, B Ck], [Bk C, Ak]]`` of the loop (``controller=None``: open loop)."""
    A, B, C, Ak, Bk, Ck, Dk = _parts(A, B, C, controller)
    return np.block([[A + B @ Dk @ C, B @ Ck], [Bk @ C, Ak]])


def closed_loop(A: ArrayLike, B: ArrayLike, C: ArrayLike, controller: Controller | None) -> ClosedLoop:
    """The full augmented system with inputs ``[u_ff; r]`` and outputs ``[y; u; e_y]``, and the controller
    states' input of the drive deficit (:attr:`ClosedLoop.Baw`) when the controller has anti-windup."""
    A, B, C, Ak, Bk, Ck, Dk = _parts(A, B, C, controller)
    n, m, p, nc = A.shape[0], B.shape[1], C.shape[0], Ak.shape[0]
    Acl = closed_loop_matrix(A, B, C, controller)
    # inputs w = [u_ff; r]
    Bcl = np.block([[B, -B @ Dk], [np.zeros((nc, m)), -Bk]])
    Ccl = np.block([[C, np.zeros((p, nc))], [Dk @ C, Ck], [C, np.zeros((p, nc))]])
    Dcl = np.block([
        [np.zeros((p, m)), np.zeros((p, p))],
        [np.eye(m), -Dk],
        [np.zeros((p, m)), -np.eye(p)],
    ])
    Baw = getattr(controller, "Baw", None)
    if Baw is not None:
        Baw = np.vstack([np.zeros((n, m)), np.asarray(Baw, dtype=float).reshape(nc, m)])
    return ClosedLoop(A=readonly(Acl), B=readonly(Bcl), C=readonly(Ccl), D=readonly(Dcl), n=n, nc=nc, m=m, p=p,
                      Baw=None if Baw is None else readonly(Baw))


def marginal_modes(Acl: ArrayLike, *, tol: float = 1e-8) -> np.ndarray:
    """Eigenvalues of ``Acl`` within ``tol`` of the unit circle (no strict stability margin exists there).

    On the paper's quarter car the invariant zero z = 1 (a constant base offset is not measured) shows up
    as such a mode when the loop contains an integrator (disturbance estimator) or an observer of the
    zeros block; it is marginal, not growing, only if it is not defective, which the certificate examines.
    """
    lam = np.linalg.eigvals(np.asarray(Acl, dtype=float)) if np.size(Acl) else np.zeros(0, complex)
    return lam[np.abs(np.abs(lam) - 1.0) < tol]
