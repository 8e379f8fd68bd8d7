"""Stage *verify* (single run): simulate the closed loop of :mod:`studio.loop` on a plant.

The state recursion is the augmented system of :func:`studio.loop.closed_loop`, so the simulated loop is
the one whose spectral radius and certificate are reported. Batched studies over many parameter points
live in :mod:`studio.verify` (on the kernels of :mod:`studio.kernels`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import DimensionError, TargetError
from .loop import closed_loop
from .lti import lsim

if TYPE_CHECKING:
    from .discretize import DiscretePlant
    from .smc import Controller

__all__ = ["Simulation", "simulate"]


@dataclass(frozen=True)
class Simulation:
    """Signals of one closed-loop run, each shaped (time, channels).

    y : (N, p) outputs; u : (N, m) total drive u_ff + u_fb; u_fb : (N, m) feedback part;
    e : (N, p) errors y - r; x : (N, n) plant state; spectral_radius : of the closed-loop state matrix.
    """

    y: np.ndarray
    u: np.ndarray
    u_fb: np.ndarray
    e: np.ndarray
    x: np.ndarray
    spectral_radius: float


def simulate(plant: DiscretePlant, controller: Controller | None, u_ff: ArrayLike, r: ArrayLike, *,
             x0: ArrayLike | None = None) -> Simulation:
    """Run ``plant`` (a :class:`~studio.discretize.DiscretePlant`, usually the *system*) under
    ``u = u_ff + u_fb`` with ``u_fb`` from ``controller`` acting on ``e_y = y - r`` (None: feed-forward only).

    Parameters
    ----------
    u_ff : (N, m) array
    r : (N, p) array
    x0 : (n,) plant initial state, default zeros; the controller starts at rest.
    """
    u_ff = np.asarray(u_ff, float)
    r = np.asarray(r, float)
    if u_ff.ndim != 2 or u_ff.shape[1] != plant.m:
        raise DimensionError(f"u_ff has shape {u_ff.shape}, expected (N, {plant.m})")
    if r.ndim != 2 or r.shape != (u_ff.shape[0], plant.p):
        raise DimensionError(f"r has shape {r.shape}, expected ({u_ff.shape[0]}, {plant.p}) like u_ff")
    if not (np.isfinite(u_ff).all() and np.isfinite(r).all()):
        raise TargetError("u_ff or r contains NaN or inf; clean the target before simulating")
    cl = closed_loop(plant.A, plant.B, plant.C, controller)
    xi0 = np.zeros(cl.n + cl.nc)
    if x0 is not None:
        xi0[: cl.n] = x0
    w = np.hstack([u_ff, r])
    # an unstable loop (spectral_radius > 1) may overflow to inf/NaN: that is its honest record, flagged by the
    # radius the run carries (studio.verify.is_unstable), not a numerical accident to warn about
    with np.errstate(over="ignore", invalid="ignore"):
        Z, X = lsim(cl.A, cl.B, cl.C, cl.D, w, x0=xi0)
    p, m = plant.p, plant.m
    y, u, e = Z[:, :p], Z[:, p : p + m], Z[:, p + m :]
    with np.errstate(over="ignore", invalid="ignore"):
        u_fb = u - u_ff
    return Simulation(
        y=readonly(y), u=readonly(u), u_fb=readonly(u_fb), e=readonly(e), x=readonly(X[:, : cl.n]),
        spectral_radius=cl.spectral_radius(),
    )
