"""Feed-forward drive design: the drive ``u_ff`` that makes the *model* track a target.

Stage ``--feedforward(target)--> Drive`` of the data flow (architecture.md; docs/paper.md step 2). Methods:

``"lq_tracking"``
    Exact finite-horizon weighted optimal tracking with regularisation on drive and drive rate
    (docs/methods.md §4.2) for any p >= m: the stationary Riccati solution decouples the KKT system, a finite
    Stein sum supplies the exact terminal correction, and four passes of stable linear recursions give the
    optimum. Equal to the dense lifted least-squares solution; time and memory linear in N.
``"stable_inversion"``
    Square models (p = m): the bounded non-causal inverse of docs/methods.md §4.1 (output shifting for relative
    degree > 1, ordered Schur split, Sylvester decoupling, stable part forward, unstable part backward),
    exact tracking of the model for non-minimum-phase models; zeros on/at the unit circle are moved
    radially inside (docs/methods.md §4.3 (c)) and the residual is measured.
``"constrained_qp"``
    Drive bounds (displacement, velocity, acceleration): the constrained optimum of the same cost over the
    whole horizon. The stage (model with the drive lags, cost, bound rows) is formulated once as CasADi
    Functions; their Jacobians and Hessians feed a primal-dual interior point whose Newton systems are
    block-tridiagonal and solved by one Riccati recursion per iteration, O(N (n + 3m)^3) per iteration,
    15-25 iterations (``limits['qp_solver'] = "riccati_ipm"``, the default). A result is accepted only if
    the solver converged and a NumPy re-check on the plain model (KKT residual, duality gap, bounds, cost)
    agrees. ``qp_solver`` = osqp / proxqp / qrqp selects the windowed CasADi ``Opti('conic')`` QP instead
    (overlapping windows whose preview follows the model's decay, the exact unconstrained cost-to-go as
    terminal cost; slightly above the optimum). Reports what the limits cost.
``"auto"``
    ``constrained_qp`` with limits, ``stable_inversion`` for square models with zeros off the unit
    circle, ``lq_tracking`` otherwise (non-square, or zeros on the unit circle: the regularised optimum).

Why the interior point is written here (numba) rather than called: general sparse QP solvers on the whole
horizon use the banded structure less well (measured in benchmarks/feedforward.py on the quarter car with
limits, 2 shared cores: Clarabel 1.5-2 s at 12,000 samples and 27-31 s at 120,000; OSQP 21-23 s at 12,000
with 5,700 iterations and 1e-6 agreement; here 0.2-0.3 s and 3.4-3.7 s; the windowed OSQP 3.3-4.4 s at
12,000 and 0.2 % above the optimum), and CasADi's structure-exploiting conic plugins did not solve a
200-stage box-bounded test (hpipm: iteration limit; fatrop: "solved" with a drive off by the full bound
range). The kernel is compiled on first use and cached on disk (10-20 s, once per version of this file).
The unconstrained LQ tracking below is the special case with no active bound (tested).

Long targets: every recursion runs through :func:`_lti_run`, which vectorises ``s[k+1] = F s[k] + G w[k]``
by blocks (one matrix product with the lifted block-Toeplitz map per block, boundary states propagated
sequentially): plain NumPy, no compiled extension, ~20 ms for 120,000 steps of a 5-state recursion.

Conventions (binding for every method)::

    x[k+1] = A x[k] + B u[k],   y[k] = C x[k],   x[0] = x0 (zeros by default),   k = 0 .. N-1
    J = sum_k ||y[k] - r[k]||_W^2 + lam ||u[k]||^2 + mu ||u[k] - u[k-1]||^2,   u[-1] = u[-2] = 0 (at rest)

``reg`` and ``reg_rate`` are dimensionless: ``lam = reg * g**2`` and ``mu = reg_rate * g**2`` with ``g`` the
peak gain (largest singular value over a frequency grid) of ``W^(1/2) C (zI - A)^-1 B``, so a value of
1e-6 means "a millionth of the strongest input-output path" whatever the units of the rig.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import DesignError, DimensionError, ProblemError, StructureError, TargetError
from .lti import finite_gramian
from .lti import run_recursion as _lti_run
from .problem import LimitsSpec, QPOptions

if TYPE_CHECKING:
    from .discretize import DiscretePlant

__all__ = [
    "Drive",
    "DriveReport",
    "DriveStats",
    "DriveWeights",
    "LimitsReport",
    "Residual",
    "feedforward",
    "peak_gain",
    "vector_relative_degree",
    "classify_zero",
    "normalize_limits",
    "limit_violation",
    "METHODS",
    "LIMIT_KEYS",
    "QP_SOLVERS",
]

METHODS = ("auto", "lq_tracking", "stable_inversion", "constrained_qp")


def _floats(v: ArrayLike) -> tuple[float, ...]:
    return tuple(float(x) for x in np.asarray(v, dtype=float).reshape(-1))


@dataclass(frozen=True)
class DriveWeights:
    """The output weight W of the tracking cost and where it came from (``"given"`` or the target's variance)."""

    source: str
    W: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "W", readonly(np.asarray(self.W, dtype=float)))


@dataclass(frozen=True)
class Residual:
    """Tracking residual ``y_d - r`` of the model under the drive, per output: RMS, RMS relative to the
    target's, largest magnitude."""

    rms: tuple[float, ...]
    relative: tuple[float, ...]
    max_abs: tuple[float, ...]


@dataclass(frozen=True)
class DriveStats:
    """RMS, peak and stroke per drive channel; with ``band`` (Hz) the fraction of each channel's power above
    it (None for short or unsampled drives)."""

    rms: tuple[float, ...]
    peak: tuple[float, ...]
    stroke: tuple[float, ...]
    band: tuple[float, float] | None = None
    power_above_band: tuple[float, ...] | None = None

    def to_json(self) -> dict[str, list[float]]:
        out = {"rms": list(self.rms), "peak": list(self.peak), "stroke": list(self.stroke)}
        if self.band is not None:
            out["band"] = list(self.band)
            out["power_above_band"] = list(self.power_above_band or ())
        return out


@dataclass(frozen=True)
class LimitsReport:
    """What the drive limits cost: per bound kind its active samples and peak fraction (``active``), the
    largest relative violation (``violation``), the cost and relative residual with and without limits."""

    active: Mapping[str, Mapping[str, list]]
    violation: Mapping[str, float]
    cost_unconstrained: float
    cost_constrained: float
    cost_increase_relative: float
    residual_relative_unconstrained: tuple[float, ...]
    residual_relative_constrained: tuple[float, ...]


@dataclass(frozen=True)
class DriveReport:
    """Summary of a feed-forward design (:func:`feedforward`); :meth:`to_json` is its JSON form
    (``results.json``, section ``feedforward``).

    ``zeros`` lists the model's invariant zeros (``re``, ``im``, ``modulus``, ``class``), or holds
    ``{"error": ...}`` when they could not be computed; ``solver`` the details of the method's solver
    (their keys depend on the method); ``stable_inversion_drive_over_lq`` the RMS and peak ratio of the exact
    inverse to the LQ drive when ``auto`` weighed them; ``limits`` the cost of the drive limits.
    """

    method: str
    method_reason: str
    N: int
    n: int
    m: int
    p: int
    Ts: float | None
    weights: DriveWeights
    reg: float
    reg_rate: float
    lam: float
    mu: float
    peak_gain: float
    cost: float
    residual: Residual
    drive: DriveStats
    zeros: Sequence[Mapping[str, float | str]] | Mapping[str, str]
    solver: Mapping[str, Any]
    stable_inversion_drive_over_lq: Mapping[str, float] | None = None
    limits: LimitsReport | None = None

    def to_json(self) -> dict[str, Any]:
        """The report as JSON-ready values (lists and dicts)."""
        out: dict[str, Any] = {
            "method": self.method, "method_reason": self.method_reason, "N": self.N, "n": self.n, "m": self.m,
            "p": self.p, "Ts": self.Ts, "weights": {"source": self.weights.source, "W": self.weights.W.tolist()},
            "reg": self.reg, "reg_rate": self.reg_rate, "lam": self.lam, "mu": self.mu, "peak_gain": self.peak_gain,
            "cost": self.cost,
            "residual": {"rms": list(self.residual.rms), "relative": list(self.residual.relative),
                         "max_abs": list(self.residual.max_abs)},
            "drive": self.drive.to_json(), "zeros": self.zeros, "solver": dict(self.solver),
        }
        if self.stable_inversion_drive_over_lq is not None:
            out["stable_inversion_drive_over_lq"] = dict(self.stable_inversion_drive_over_lq)
        if self.limits is not None:
            lim = self.limits
            out["limits"] = {
                "active": {k: dict(v) for k, v in lim.active.items()}, "violation": dict(lim.violation),
                "cost_unconstrained": lim.cost_unconstrained, "cost_constrained": lim.cost_constrained,
                "cost_increase_relative": lim.cost_increase_relative,
                "residual_relative_unconstrained": list(lim.residual_relative_unconstrained),
                "residual_relative_constrained": list(lim.residual_relative_constrained),
            }
        return out


@dataclass(frozen=True)
class Drive:
    """A feed-forward drive and the model trajectory it produces.

    Attributes
    ----------
    u_ff : ndarray, shape (N, m)
        Drive, read-only.
    x_d : ndarray, shape (N, n)
        Model state trajectory under ``u_ff`` from ``x0`` (``x_d[0] = x0``).
    y_d : ndarray, shape (N, p)
        Model output ``C x_d``.
    method : str
        Method that produced the drive (``"lq_tracking"``, ...).
    report : DriveReport or None
        Summary: residual per output on the model, drive RMS/peak, the weights and regularisation used,
        invariant zeros and their classes, solver details (:meth:`DriveReport.to_json` for JSON).
    """

    u_ff: np.ndarray
    x_d: np.ndarray
    y_d: np.ndarray
    method: str
    report: DriveReport | None = None

    def __post_init__(self):
        for name in ("u_ff", "x_d", "y_d"):
            object.__setattr__(self, name, readonly(getattr(self, name)))


# --------------------------------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------------------------------


def _plant_matrices(plant):
    try:
        A = np.asarray(plant.A, dtype=float)
        B = np.asarray(plant.B, dtype=float)
        C = np.asarray(plant.C, dtype=float)
    except AttributeError as exc:
        raise DimensionError(
            f"plant must have attributes A, B, C (a discrete-time model such as "
            f"studio.discretize.DiscretePlant); got {type(plant).__name__} without {exc.name!r}"
        ) from None
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
        raise DimensionError(f"plant.A has shape {A.shape}, expected a square (n, n) matrix with n >= 1")
    n = A.shape[0]
    if B.ndim != 2 or B.shape[0] != n or B.shape[1] == 0:
        raise DimensionError(f"plant.B has shape {B.shape}, expected ({n}, m) with m >= 1")
    if C.ndim != 2 or C.shape[1] != n or C.shape[0] == 0:
        raise DimensionError(f"plant.C has shape {C.shape}, expected (p, {n}) with p >= 1")
    for name, M in (("A", A), ("B", B), ("C", C)):
        if not np.all(np.isfinite(M)):
            raise DimensionError(f"plant.{name} contains NaN or inf; the model must be finite")
    D = getattr(plant, "D", None)
    if D is not None:
        D = np.asarray(D, dtype=float)
        if D.size and np.any(D != 0.0):
            raise StructureError(
                "plant.D is nonzero; the feed-forward assumes a strictly proper sampled model "
                "(y[k] = C x[k]); a ZOH-sampled rig has D = 0"
            )
    Ts = getattr(plant, "Ts", None)
    Ts = float(Ts) if Ts is not None else None
    return A, B, C, Ts


def _target(r, p):
    if not isinstance(r, np.ndarray) and not hasattr(r, "__array__"):
        raise TargetError(f"target r must be an array of shape (N, {p}); got {type(r).__name__}")
    r = np.asarray(r, dtype=float)
    if r.ndim != 2 or r.shape[1] != p:
        raise DimensionError(
            f"target r has shape {r.shape}, expected (N, {p}) (time along axis 0, one column per "
            f"output); reshape a single-output target with r.reshape(-1, 1)"
        )
    bad = ~np.isfinite(r)
    if bad.any():
        k, i = np.argwhere(bad)[0]
        raise TargetError(
            f"target r contains {int(bad.sum())} NaN/inf value(s), first at sample {k}, output {i}; "
            f"clean or interpolate the target before designing the drive"
        )
    return r


def _weights(weights, r):
    p = r.shape[1]
    if weights is None:
        var = r.var(axis=0)
        vmax = float(var.max())
        floor = 1e-12 * vmax if vmax > 0 else 1.0
        return np.diag(1.0 / np.maximum(var, floor)), "1/var(r)"
    W = np.asarray(weights, dtype=float)
    if W.ndim == 1:
        if W.shape != (p,):
            raise DimensionError(f"weights has shape {W.shape}, expected ({p},) or ({p}, {p})")
        W = np.diag(W)
    if W.shape != (p, p):
        raise DimensionError(f"weights has shape {W.shape}, expected ({p},) or ({p}, {p})")
    if not np.all(np.isfinite(W)):
        raise DimensionError("weights contain NaN or inf")
    if not np.allclose(W, W.T, rtol=1e-12, atol=1e-14 * max(1.0, np.abs(W).max())):
        raise DimensionError("weights matrix is not symmetric; pass a symmetric positive semidefinite W")
    W = 0.5 * (W + W.T)
    ev = np.linalg.eigvalsh(W)
    if ev.min() < -1e-12 * max(1.0, ev.max()) or ev.max() <= 0:
        raise DimensionError(
            f"weights must be positive semidefinite and nonzero; eigenvalues range {ev.min():.3g}..{ev.max():.3g}"
        )
    return W, "user"


def _sqrtm_psd(W):
    ev, V = np.linalg.eigh(W)
    return (V * np.sqrt(np.maximum(ev, 0.0))) @ V.T


# --------------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------------


def peak_gain(A: ArrayLike, B: ArrayLike, C: ArrayLike, *, n_grid: int = 1024) -> float:
    """Largest singular value of ``C (zI - A)^-1 B`` on the unit circle (frequency grid).

    The grid is uniform in ``[0, pi]`` plus the angles of the eigenvalues of ``A`` (so that lightly damped
    resonances are hit). Points closer than 1e-9 to a pole are skipped, so a model with an integrator has
    a finite (large) value.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    C = np.asarray(C, float)
    n = A.shape[0]
    eig = np.linalg.eigvals(A)
    w = np.unique(np.concatenate([np.linspace(0.0, np.pi, n_grid), np.abs(np.angle(eig))]))
    z = np.exp(1j * w)
    dist = np.min(np.abs(eig[None, :] - z[:, None]), axis=1)
    z = z[dist >= 1e-9]  # skip points on a pole (integrators)
    M = z[:, None, None] * np.eye(n)[None] - A[None].astype(complex)
    with np.errstate(all="ignore"):
        G = C[None] @ np.linalg.solve(M, np.broadcast_to(B.astype(complex), (z.size,) + B.shape))
        s = np.linalg.svd(G, compute_uv=False)[:, 0]
    s = s[np.isfinite(s)]
    return float(s.max()) if s.size else 0.0


# --------------------------------------------------------------------------------------------------
# LQ tracking (docs/methods.md §4.2): backward Riccati + costate sweep, forward pass
# --------------------------------------------------------------------------------------------------


def _lq_augment(A, B, C, W, x0, lam, mu):
    """Stage data of J in the state z = [x; u_prev] (or z = x when mu = 0)."""
    n, m = B.shape
    QW = C.T @ W @ C
    if mu > 0.0:
        nz = n + m
        Az = np.zeros((nz, nz))
        Az[:n, :n] = A
        Bz = np.vstack([B, np.eye(m)])
        Qz = np.zeros((nz, nz))
        Qz[:n, :n] = QW
        Qz[n:, n:] = mu * np.eye(m)
        Sz = np.vstack([np.zeros((n, m)), -mu * np.eye(m)])
        z0 = np.concatenate([x0, np.zeros(m)])
    else:
        Az, Bz, Qz, Sz = A, B, QW, np.zeros((n, m))
        z0 = x0.copy()
    R = (lam + mu) * np.eye(m)
    return Az, Bz, Qz, Sz, R, z0


def _lq_tracking_loop(Az, Bz, Qz, Sz, R, q, z0):
    """Reference implementation: time-varying Riccati gains over the whole horizon (O(N) Python loop)."""
    N, nz = q.shape
    m = Bz.shape[1]
    P = np.zeros((nz, nz))
    p = np.zeros(nz)
    Ks = np.empty((N, m, nz))
    vs = np.empty((N, m))
    for k in range(N - 1, -1, -1):
        H = R + Bz.T @ P @ Bz
        sol = np.linalg.solve(0.5 * (H + H.T), np.hstack([Sz.T + Bz.T @ P @ Az, (Bz.T @ p)[:, None]]))
        K, v = sol[:, :nz], sol[:, nz]
        Ks[k], vs[k] = K, v
        p = q[k] + (Az - Bz @ K).T @ p
        P = Qz + Az.T @ P @ Az - (Sz + Az.T @ P @ Bz) @ K
        P = 0.5 * (P + P.T)
    u = np.empty((N, m))
    z = z0.copy()
    for k in range(N):
        u[k] = -Ks[k] @ z - vs[k]
        z = Az @ z + Bz @ u[k]
    return u


def _lq_tracking(A, B, C, W, r, x0, lam, mu):
    """Exact minimiser of J over u[0..N-1] (docs/methods.md §4.2); returns u (N, m), x (N+1, n), info.

    The finite-horizon optimum is computed without time-varying gains: with P the stabilising solution
    of the stationary Riccati equation (scipy ``solve_discrete_are`` with cross term), the KKT conditions
    decouple exactly as ``lambda_k = P z_k + p_k`` with

        p_k = Fc' p_{k+1} + q_k,          z_{k+1} = Fc z_k - Bz H^-1 Bz' p_{k+1},   Fc = Az - Bz K,

    and the terminal condition lambda_N = 0 becomes p_N = -P z_N. By superposition
    z_N = z_N^0 + Gamma p_N with Gamma = -sum_j Fc^j Bz H^-1 Bz' Fc'^j (a finite Stein sum, by doubling), so
    p_N solves (I + P Gamma) p_N = -P z_N^0. Two backward and two forward passes of stable LTI recursions
    (vectorised, :func:`_lti_run`) give the exact optimum in O(N). If the Riccati equation has no
    stabilising solution, the time-varying Riccati sweep is run instead (exact, slower).
    """
    import scipy.linalg as sla

    N, p = r.shape
    n, m = B.shape
    if lam + mu <= 0.0:
        raise DesignError(
            "reg and reg_rate are both zero: the last drive sample does not influence the tracking cost, "
            "so the optimum is not unique; set reg > 0 (e.g. 1e-9) or reg_rate > 0"
        )
    Az, Bz, Qz, Sz, R, z0 = _lq_augment(A, B, C, W, x0, lam, mu)
    nz = Az.shape[0]
    q = np.zeros((N, nz))
    q[:, :n] = -(r @ (W @ C))  # q_k = [-C' W r_k; 0]
    info = {}
    P = None
    try:
        P = sla.solve_discrete_are(Az, Bz, Qz, R, s=Sz)
        P = 0.5 * (P + P.T)
        H = R + Bz.T @ P @ Bz
        H = 0.5 * (H + H.T)
        sol = np.linalg.solve(H, np.hstack([Sz.T + Bz.T @ P @ Az, Bz.T]))
        K, Hb = sol[:, :nz], sol[:, nz:]
        Fc = Az - Bz @ K
        rho = float(max(abs(np.linalg.eigvals(Fc))))
        resid = Qz + Az.T @ P @ Az - (Sz + Az.T @ P @ Bz) @ K - P
        dare_rel = float(np.abs(resid).max() / max(np.abs(P).max(), 1e-300))
        if not (rho < 1.0 - 1e-9 and dare_rel < 1e-9):
            P = None
    except (np.linalg.LinAlgError, ValueError):
        P = None
    extras = {"Az": Az, "Bz": Bz, "Qz": Qz, "Sz": Sz, "R": R, "q": q, "P": None, "pz": None}
    if P is None:
        u = _lq_tracking_loop(Az, Bz, Qz, Sz, R, q, z0)
        info.update(algorithm="time-varying Riccati sweep (no stabilising stationary solution)")
    else:
        G = Bz @ Hb  # Bz H^-1 Bz'

        def sweep(pN):
            seq = _lti_run(Fc.T, np.eye(nz), q[N - 1 : 0 : -1], pN)  # p_N, p_{N-1}, ..., p_1
            pz = seq[::-1]  # p_1 .. p_N
            v = pz @ Hb.T  # H^-1 Bz' p_{k+1}, k = 0..N-1
            z = _lti_run(Fc, -Bz, v, z0)  # z_0 .. z_N
            return z, v, pz

        z, v, _ = sweep(np.zeros(nz))
        Gamma = -finite_gramian(Fc, G, N)  # sum_{j<N} Fc^j G Fc'^j
        pN = np.linalg.solve(np.eye(nz) + P @ Gamma, -P @ z[N])
        z, v, pz = sweep(pN)
        u = -(z[:N] @ K.T) - v
        extras.update(P=P, pz=np.vstack([np.zeros((1, nz)), pz]), Fc=Fc, K=K, H=H, Hb=Hb)  # pz[k] = p_k
        info.update(
            algorithm="stationary Riccati decoupling + terminal correction (exact finite horizon)",
            closed_loop_radius=rho,
            riccati_residual=dare_rel,
        )
    x = _lti_run(A, B, u, x0)  # the drive applied to the plant model itself
    return u, x, info, extras


# --------------------------------------------------------------------------------------------------
# square stable inversion (docs/methods.md §4.1)
# --------------------------------------------------------------------------------------------------

TOL_UNIT = 1e-6  # |z| within this of 1: "on the unit circle" (a double zero at z = 1 splits by ~sqrt(eps))
DECAY_TOL = 1e-10  # padding / preview: samples until a mode has decayed to this fraction


def vector_relative_degree(A: ArrayLike, B: ArrayLike, C: ArrayLike, *,
                           tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Relative degree per output and the decoupling matrix (output shifting, docs/methods.md §4.1).

    Returns ``(d, C_shift, D_star)`` with ``d[i]`` the smallest ``d >= 1`` such that
    ``c_i A^(d-1) B != 0`` (relative to ``tol |c_i| |A|^(d-1) |B|``), ``C_shift`` rows ``c_i A^(d_i - 1)``
    (so ``C_shift x[k] = y[k + d - 1]`` row by row) and ``D_star = C_shift B``.
    """
    n = A.shape[0]
    nA = max(np.linalg.norm(A, 2), 1e-300)
    nB = np.linalg.norm(B, 2)
    d, rows = [], []
    for i, ci in enumerate(C):
        v = ci.copy()
        scale = np.linalg.norm(ci) * nB
        for j in range(n):
            if np.linalg.norm(v @ B) > tol * scale * nA**j:
                break
            v = v @ A
        else:
            raise StructureError(
                f"output {i} is not influenced by the drive (c_i A^j B = 0 for j < n); remove it or use "
                f"method='lq_tracking'"
            )
        d.append(j + 1)
        rows.append(v)
    Cs = np.array(rows)
    return d, Cs, Cs @ B


def _decay_samples(radius, tol=DECAY_TOL, cap=10**7):
    """Samples until ``radius**k < tol`` (radius < 1); 0 for radius 0; ``cap`` if it does not decay."""
    if radius <= 0.0:
        return 0
    if radius >= 1.0:
        return cap
    return int(min(cap, math.ceil(math.log(tol) / math.log(radius))))


def _ordered_split(M, tol_unit):
    """Real Schur form of M ordered as [stable | unit circle | unstable] with the block sizes."""
    import scipy.linalg as sla

    ev = np.linalg.eigvals(M)
    a = np.abs(ev)
    n_s = int(np.sum(a < 1.0 - tol_unit))
    n_c = int(np.sum(np.abs(a - 1.0) <= tol_unit))
    T, U, sdim = sla.schur(M, output="real", sort=lambda re, im: math.hypot(re, im) <= 1.0 + tol_unit)
    if sdim != n_s + n_c:
        raise StructureError(
            "could not separate the stable and unstable zeros of the inverse system (eigenvalues too close "
            "to |z| = 1 + tol); use method='lq_tracking'"
        )
    if n_c and n_s:
        T1, U1, s1 = sla.schur(T[:sdim, :sdim], output="real", sort=lambda re, im: math.hypot(re, im) < 1.0 - tol_unit)
        if s1 != n_s:
            raise StructureError(
                "could not separate zeros on the unit circle from stable ones; use method='lq_tracking'"
            )
        Z = np.eye(M.shape[0])
        Z[:sdim, :sdim] = U1
        U = U @ Z
        T = Z.T @ T @ Z
    return T, U, n_s, n_c


def _stable_inversion(A, B, C, r, x0, eps_radial):
    """Bounded (non-causal) inverse of a square model (docs/methods.md §4.1). Returns u, x_ref (N+1, n), info.

    1. output shifting: rows ``c_i A^(d_i - 1)`` make the relative degree one (``D* = C_s B`` invertible);
    2. inverse system ``x+ = (I - B D*^-1 C_s) A x + B D*^-1 ys+``, ordered real Schur split
       [stable | unit circle | unstable], Sylvester decoupling of the forward and backward parts;
    3. zeros on or within ``eps_radial`` of the unit circle (no usable dichotomy: a zero at 1.00004 needs
       ~10^5 samples of pre-actuation) are moved radially inside, to modulus ``<= 1 - eps_radial``
       (docs/methods.md §4.3 (c)); the inverse is then approximate and the residual is measured, not assumed;
    4. forward part from ``x0``, backward part from the bounded end value of a target held at its last
       sample (exact for that extension), ``u_k = D*^-1 (ys_{k+1} - C_s A x_k)``.
    """
    import scipy.linalg as sla

    N, p = r.shape
    n, m = B.shape
    d, Cs, Ds = vector_relative_degree(A, B, C)
    cond = np.linalg.cond(Ds)
    if not np.isfinite(cond) or cond > 1e12:
        raise StructureError(
            f"the decoupling matrix C_s B of the shifted outputs is singular (condition {cond:.3g}, relative "
            f"degrees {d}); the square inverse does not exist, use method='lq_tracking'"
        )
    dmax = max(d)
    ext = np.vstack([r, np.repeat(r[-1:], dmax, axis=0)])  # target held at its last value
    ys = np.column_stack([ext[di - 1 : di - 1 + N + 1, i] for i, di in enumerate(d)])  # ys_0 .. ys_N
    Dinv = np.linalg.inv(Ds)
    Binv = B @ Dinv
    Ainv = (np.eye(n) - Binv @ Cs) @ A
    band = max(TOL_UNIT, eps_radial)
    T, U, n_s, n_c = _ordered_split(Ainv, band)
    n_f = n_s + n_c
    Tf = T[:n_f, :n_f].copy()
    if n_c:
        if eps_radial <= 0.0:
            raise StructureError(
                f"the model has {n_c} zero(s) on the unit circle and reg = 0: no bounded inverse exists "
                f"(docs/methods.md §4.3); set reg > 0 (zeros move radially by sqrt(reg)) or use method='lq_tracking'"
            )
        blk = Tf[n_s:, n_s:]
        top = float(max(abs(np.linalg.eigvals(blk))))
        Tf[n_s:, n_s:] = blk * ((1.0 - eps_radial) / top)  # all of them now at modulus <= 1 - eps
    Tu = T[n_f:, n_f:]
    Tfu = T[:n_f, n_f:]
    X = sla.solve_sylvester(Tf, -Tu, -Tfu) if n_f and n - n_f else np.zeros((n_f, n - n_f))
    Q = U.copy()
    Q[:, n_f:] = U[:, :n_f] @ X + U[:, n_f:]
    Qi = np.eye(n)
    Qi[:n_f, n_f:] = -X
    Qi = Qi @ U.T
    Bq = Qi @ Binv
    xi0 = Qi @ x0
    xi = np.empty((N + 1, n))
    if n_f:
        xi[:, :n_f] = _lti_run(Tf, Bq[:n_f], ys[1:], xi0[:n_f])
    if n - n_f:
        Bu = Bq[n_f:]
        Tui = np.linalg.inv(Tu)
        end = np.linalg.solve(Tu - np.eye(n - n_f), -Bu @ ys[N])  # bounded solution for a held target
        back = _lti_run(Tui, -Tui @ Bu, ys[N:0:-1], end)  # xi_N, xi_{N-1}, ..., xi_0
        xi[:, n_f:] = back[::-1]
    x_ref = xi @ Q.T
    u = (ys[1:] - x_ref[:N] @ (Cs @ A).T) @ Dinv.T
    ev = np.linalg.eigvals(Ainv)
    a = np.abs(ev)
    loud = np.flatnonzero(np.abs(r - C @ x0).max(axis=1) > 1e-9 * max(np.abs(r).max(), 1e-300))
    quiet = int(loud[0]) if loud.size else int(N)  # samples before the target leaves its initial value
    unstable = a[a > 1.0 + band]
    stable_nz = a[(a < 1.0 - band) & (a > 1e-12)]
    info = {
        "algorithm": "ordered Schur split + Sylvester decoupling; stable part forward, unstable part backward",
        "relative_degree": [int(v) for v in d],
        "decoupling_condition": float(cond),
        "inverse_eigenvalues": [[float(z.real), float(z.imag)] for z in sorted(ev, key=abs)],
        "n_stable": int(n_s),
        "n_unit_circle": int(n_c),
        "unit_circle_band": float(band),
        "n_unstable": int(n - n_f),
        "radial_perturbation": float(eps_radial) if n_c else 0.0,
        # pre-actuation the target's quiet lead-in must cover (slowest unstable zero), and the post-
        # actuation the drive needs after the target ends (slowest stable zero)
        "lead_in_samples": _decay_samples(1.0 / unstable.min()) if unstable.size else 0,
        "post_actuation_samples": _decay_samples(stable_nz.max()) if stable_nz.size else 0,
        "target_extension": "held at last sample",
        "target_quiet_lead_in": quiet,
        "lead_in_sufficient": bool(quiet >= (_decay_samples(1.0 / unstable.min()) if unstable.size else 0)),
        "initial_state_mismatch": float(np.linalg.norm(x_ref[0] - x0) / max(np.abs(x_ref).max(), 1e-300)),
    }
    return u, x_ref, info


# --------------------------------------------------------------------------------------------------
# drive limits: options, bounds, checks
# --------------------------------------------------------------------------------------------------

LIMIT_KEYS = ("displacement", "velocity", "acceleration")
LIMIT_OPTIONS = ("qp_solver", "window", "preview")
#: "riccati_ipm": the whole-horizon interior point (default); the others: the CasADi Opti('conic') plugin
#: that solves the overlapping windows of the windowed QP
QP_SOLVERS = ("riccati_ipm", "osqp", "proxqp", "qrqp")
WINDOWED_QP_SOLVERS = QP_SOLVERS[1:]


def normalize_limits(limits: LimitsSpec | Mapping[str, Any] | None, m: int, Ts: float | None,
                     qp: QPOptions | None = None) -> tuple[dict[str, np.ndarray] | None, dict[str, Any]]:
    """Validate drive limits; returns (bounds dict of (m,) arrays, options dict) or (None, {}).

    ``limits`` is the typed :class:`studio.problem.LimitsSpec` with its :class:`studio.problem.QPOptions`
    ``qp``, or a mapping with the same keys: ``displacement`` (|u_k| <= U), ``velocity``
    (|u_k - u_{k-1}| / Ts <= V) and ``acceleration`` (|u_k - 2 u_{k-1} + u_{k-2}| / Ts^2 <= Acc), each a
    positive number or a list of m (``inf`` = none), in the drive's units (u_{-1} = u_{-2} = 0: the rig
    starts at rest); options ``qp_solver`` (one of QP_SOLVERS, default "riccati_ipm": the whole horizon at
    once), and, for the windowed solvers only, ``window`` and ``preview`` (samples, default from the model's
    decay).
    """
    if limits is None:
        return None, {}
    if isinstance(limits, LimitsSpec):
        values = {key: getattr(limits, key) for key in LIMIT_KEYS}
        q = qp if qp is not None else QPOptions()
        options = {"qp_solver": q.qp_solver, "window": q.window, "preview": q.preview}
    elif isinstance(limits, Mapping):
        if qp is not None:
            raise ProblemError("give the QP options in the limits mapping or as qp, not both")
        unknown = sorted(set(limits) - set(LIMIT_KEYS) - set(LIMIT_OPTIONS))
        if unknown:
            raise ProblemError(
                f"unknown drive-limit key(s) {unknown}; allowed: {', '.join(LIMIT_KEYS + LIMIT_OPTIONS)}"
            )
        values = {key: limits.get(key) for key in LIMIT_KEYS}
        options = {key: limits[key] for key in LIMIT_OPTIONS if key in limits}
    else:
        raise ProblemError(
            f"limits must be a studio.problem.LimitsSpec or a mapping with keys among {LIMIT_KEYS + LIMIT_OPTIONS}; "
            f"got {type(limits).__name__}"
        )
    bounds = {}
    for key in LIMIT_KEYS:
        if values[key] is None:
            continue
        v = np.asarray(values[key], dtype=float).reshape(-1)
        if v.size == 1:
            v = np.repeat(v, m)
        if v.shape != (m,):
            raise DimensionError(f"limits[{key!r}] has {v.size} entries, expected 1 or {m} (one per drive channel)")
        if np.any(np.isnan(v)) or np.any(v <= 0):
            raise ProblemError(f"limits[{key!r}] must be > 0 (use inf for no bound); got {v.tolist()}")
        if np.all(np.isinf(v)):
            continue
        if key != "displacement" and not (Ts and Ts > 0):
            raise ProblemError(f"limits[{key!r}] needs the plant's sampling time Ts > 0")
        bounds[key] = v
    opts = {"qp_solver": QP_SOLVERS[0]}
    if "qp_solver" in options:
        if options["qp_solver"] not in QP_SOLVERS:
            raise ProblemError(f"limits['qp_solver'] = {options['qp_solver']!r}; allowed: {', '.join(QP_SOLVERS)}")
        opts["qp_solver"] = options["qp_solver"]
    for key in ("window", "preview"):
        if options.get(key) is not None:
            val = options[key]
            if not (isinstance(val, (int, np.integer)) and val >= (1 if key == "window" else 0)):
                raise ProblemError(
                    f"limits[{key!r}] must be an integer number of samples (>= 1 for window); got {val!r}"
                )
            if opts["qp_solver"] not in WINDOWED_QP_SOLVERS:
                raise ProblemError(
                    f"limits[{key!r}] applies to the windowed QP only, but qp_solver = {opts['qp_solver']!r} solves "
                    f"the whole horizon at once; remove {key!r} or set qp_solver to one of "
                    f"{', '.join(WINDOWED_QP_SOLVERS)}"
                )
            opts[key] = int(val)
    return (bounds or None), opts


def _bound_steps(bounds, Ts):
    """Per-sample bounds on u, first and second differences (arrays (m,) or None)."""
    U = bounds.get("displacement")
    V = bounds["velocity"] * Ts if "velocity" in bounds else None
    Acc = bounds["acceleration"] * Ts * Ts if "acceleration" in bounds else None
    return U, V, Acc


def limit_violation(u: np.ndarray, bounds: Mapping[str, np.ndarray], Ts: float | None) -> dict[str, float]:
    """Largest violation of each bound relative to the bound (0 when respected), per kind."""
    U, V, Acc = _bound_steps(bounds, Ts)
    m = u.shape[1]
    up = np.vstack([np.zeros((2, m)), u])
    out = {}
    for key, val, b in (
        ("displacement", u, U),
        ("velocity", up[2:] - up[1:-1], V),
        ("acceleration", up[2:] - 2 * up[1:-1] + up[:-2], Acc),
    ):
        if b is not None:
            out[key] = float(np.max(np.maximum(np.abs(val) - b, 0.0) / b))
    return out


def _window_violation(Uw, up1, up2, U, V, Acc):
    """Largest relative bound violation of a window's drive (m, L) given the two samples before it."""
    if Uw is None or not np.all(np.isfinite(Uw)):
        return np.inf
    full = np.hstack([np.reshape(up2, (-1, 1)), np.reshape(up1, (-1, 1)), Uw])
    worst = 0.0
    d1 = full[:, 2:] - full[:, 1:-1]
    d2 = full[:, 2:] - 2 * full[:, 1:-1] + full[:, :-2]
    for val, b in ((full[:, 2:], U), (d1, V), (d2, Acc)):
        if b is not None:
            worst = max(worst, float(np.max((np.abs(val) - b[:, None]) / b[:, None])))
    return worst


def _repair(u, U, V, Acc):
    """Forward pass that moves each sample into the interval allowed by the bounds given the past.

    Used only to remove solver round-off (violations of ~1e-9): the change is reported."""
    u = np.array(u, float)
    N, m = u.shape
    for i in range(m):
        lo_u = -U[i] if U is not None else -np.inf
        hi_u = U[i] if U is not None else np.inf
        v = V[i] if V is not None else np.inf
        a = Acc[i] if Acc is not None else np.inf
        p1 = p2 = 0.0
        col = u[:, i].tolist()
        for k in range(N):
            lo = max(lo_u, p1 - v, 2 * p1 - p2 - a)
            hi = min(hi_u, p1 + v, 2 * p1 - p2 + a)
            c = col[k]
            if lo <= hi:
                c = lo if c < lo else (hi if c > hi else c)
            col[k] = c
            p2, p1 = p1, c
        u[:, i] = col
    return u


# --------------------------------------------------------------------------------------------------
# drive limits, windowed: CasADi Opti('conic') QP over overlapping windows, unconstrained cost-to-go as
# terminal cost (qp_solver = "osqp", "proxqp", "qrqp")
# --------------------------------------------------------------------------------------------------


def _tv_policy(Az, Bz, Qz, Sz, R, q, P_end, p_end):
    """Time-varying LQ policy over a segment: ``u_k* = -K_k z_k - h_k`` and ``H_k`` (k = 0..L-1), backward
    from the cost-to-go ``z'P_end z + 2 p_end' z`` at the segment's end (zero at the horizon's end)."""
    L, nz = q.shape
    m = Bz.shape[1]
    P = np.array(P_end, float)
    pv = np.array(p_end, float)
    Ks = np.empty((L, m, nz))
    Hs = np.empty((L, m, m))
    hs = np.empty((L, m))
    for k in range(L - 1, -1, -1):
        H = R + Bz.T @ P @ Bz
        H = 0.5 * (H + H.T)
        sol = np.linalg.solve(H, np.hstack([Sz.T + Bz.T @ P @ Az, (Bz.T @ pv)[:, None]]))
        K = sol[:, :nz]
        Ks[k], Hs[k], hs[k] = K, H, sol[:, nz]
        pv = q[k] + (Az - Bz @ K).T @ pv
        P = Qz + Az.T @ P @ Az - (Sz + Az.T @ P @ Bz) @ K
        P = 0.5 * (P + P.T)
    return Ks, Hs, hs


class _WindowQP:
    """CasADi Opti('conic') QP of one window of L samples (built once, re-solved with new parameters).

    Variables X (n, L+1) and U (m, L) with the model as equality constraints and the drive bounds on u, its
    first and second differences (u_{-1}, u_{-2} from the previous window). The objective is the window's
    part of J plus the unconstrained cost-to-go at its end, written in completed-square form
    ``sum_k ||H_k^(1/2) (u_k + K_k z_k + h_k)||^2`` (z_k = [x_k; u_{k-1}], LQ policy ``u* = -K z - h``):
    equal to it up to a constant (telescoping the Riccati recursion), but with a Hessian that is well
    conditioned in the drive, so the first-order QP solver needs far fewer iterations."""

    def __init__(self, A, B, nz, L, U, V, Acc, solver):
        import casadi as ca

        n, m = B.shape
        self.n, self.m, self.L, self.nz = n, m, L, nz
        opti = ca.Opti("conic")
        self.X = X = opti.variable(n, L + 1)
        self.U = Uv = opti.variable(m, L)
        self.x_init = opti.parameter(n)
        self.u_prev = opti.parameter(m)
        self.u_prev2 = opti.parameter(m)
        self.Kp = opti.parameter(m * nz, L)
        self.Hp = opti.parameter(m * m, L)
        self.hp = opti.parameter(m, L)
        opti.subject_to(X[:, 0] == self.x_init)
        opti.subject_to(X[:, 1:] == ca.mtimes(ca.DM(A), X[:, :L]) + ca.mtimes(ca.DM(B), Uv))
        Uprev = ca.horzcat(self.u_prev, Uv[:, :-1]) if L > 1 else self.u_prev
        Z = ca.vertcat(X[:, :L], Uprev) if nz > n else X[:, :L]
        KZ = ca.vertcat(*[ca.sum1(self.Kp[i * nz : (i + 1) * nz, :] * Z) for i in range(m)])
        D = Uv + KZ + self.hp
        J = 0
        for i in range(m):
            Ei = 0
            for j in range(m):
                Ei = Ei + self.Hp[i * m + j, :] * D[j, :]
            J = J + ca.sumsqr(Ei)
        opti.minimize(J)
        dU = ca.horzcat(Uv[:, 0] - self.u_prev, Uv[:, 1:] - Uv[:, :-1]) if L > 1 else Uv[:, 0] - self.u_prev

        def rep(b):
            return ca.repmat(ca.DM(b), 1, L)

        if U is not None:
            opti.subject_to(opti.bounded(-rep(U), Uv, rep(U)))
        if V is not None:
            opti.subject_to(opti.bounded(-rep(V), dU, rep(V)))
        if Acc is not None:
            up = ca.horzcat(self.u_prev2, self.u_prev, Uv)
            ddU = up[:, 2:] - 2 * up[:, 1:-1] + up[:, :-2]
            opti.subject_to(opti.bounded(-rep(Acc), ddU, rep(Acc)))
        self.opti = opti
        self.solver = solver
        self.tight = None
        self._configure(False)

    def _configure(self, tight):
        if tight == self.tight:
            return
        opts = {"error_on_fail": False}
        if self.solver == "osqp":
            # ADMM to a moderate tolerance, then polishing: the polished solution solves the KKT system of
            # the detected active set exactly (checked against Clarabel in the tests). alpha = 1.8 halves
            # the iterations on these problems; a window whose polished solution still violates a bound
            # is solved again with tight tolerances (``tight``).
            eps = 1e-9 if tight else 1e-6
            opts["osqp"] = {
                "eps_abs": eps, "eps_rel": eps, "alpha": 1.8, "max_iter": 400000, "polish": True,
                "polish_refine_iter": 10, "verbose": False,
            }
        elif self.solver == "qrqp":
            opts.update(print_iter=False, print_header=False, print_info=False, max_iter=100000)
        self.opti.solver(self.solver, opts)
        self.tight = tight

    def solve(self, x_init, u_prev, u_prev2, Ks, Hs, hs, U0, X0, *, tight=False):
        """Ks (L, m, nz), Hs (L, m, m) the policy's H_k (its Cholesky factor is used), hs (L, m)."""
        self._configure(tight)
        o = self.opti
        L, m, nz = self.L, self.m, self.nz
        Hc = np.transpose(np.linalg.cholesky(Hs), (0, 2, 1))  # upper factors: H = Hc' Hc
        o.set_value(self.x_init, x_init)
        o.set_value(self.u_prev, u_prev)
        o.set_value(self.u_prev2, u_prev2)
        o.set_value(self.Kp, Ks.reshape(L, m * nz).T)
        o.set_value(self.Hp, Hc.reshape(L, m * m).T)
        o.set_value(self.hp, hs.T)
        o.set_initial(self.U, U0)
        o.set_initial(self.X, X0)
        try:
            sol = o.solve_limited()  # status checked by the caller (solve() raises on any non-success)
        except RuntimeError as exc:
            return None, None, str(o.stats().get("return_status", exc)), False
        st = o.stats()
        U = np.asarray(sol.value(self.U), float).reshape(self.m, self.L)
        X = np.asarray(sol.value(self.X), float).reshape(self.n, self.L + 1)
        return U, X, str(st.get("return_status", "unknown")), bool(st.get("success", False))


def _windowed_qp(A, B, C, W, r, x0, lam, mu, bounds, opts, Ts, unc):
    """Windowed QP (docs/methods.md §4.2 with bounds). ``unc`` = (u, x, info, extras) of the unconstrained optimum.

    Each window of length ``window + preview`` is solved with the drive bounds and, as terminal cost, the
    unconstrained cost-to-go ``z'P z + 2 p_k' z`` (stationary Riccati matrix and the exact costate), so a
    window whose bounds are inactive reproduces the exact unconstrained optimum (see :class:`_WindowQP` for
    the completed-square form actually passed to the solver); the first ``window`` samples are kept
    and the next window starts from the resulting state. The preview is chosen from the model's decay
    (samples until the slowest plant mode has decayed to 1e-3, clamped to [20, 4000]); the window
    keeps 3 previews."""
    N, p = r.shape
    n, m = B.shape
    u_unc, x_unc, _, extras = unc
    P, pz = extras["P"], extras["pz"]
    rho_A = float(max(abs(np.linalg.eigvals(A))))
    rho = rho_A if rho_A < 1.0 else float(max(abs(np.linalg.eigvals(extras.get("Fc", A)))))
    preview = opts.get("preview", int(min(4000, max(20, _decay_samples(rho, 1e-3)))))
    window = opts.get("window", max(200, 3 * preview))
    U, V, Acc = _bound_steps(bounds, Ts)
    solver = opts["qp_solver"]
    Az, Bz, q = extras["Az"], extras["Bz"], extras["q"]
    nz = Az.shape[0]
    tv_all = None
    if P is None:  # no stationary solution: time-varying policy over the whole horizon (slow, exact)
        tv_all = _tv_policy(Az, Bz, extras["Qz"], extras["Sz"], extras["R"], q, np.zeros((nz, nz)), np.zeros(nz))
    fns = {}
    u = np.empty((N, m))
    x_cur = np.array(x0, float)
    up1 = np.zeros(m)
    up2 = np.zeros(m)
    statuses = {}
    k0 = 0
    nwin = 0
    refined = 0
    while k0 < N:
        L = min(window + preview, N - k0)
        last = k0 + L == N
        keep = L if last else window
        if L not in fns:
            fns[L] = _WindowQP(A, B, nz, L, U, V, Acc, solver)
        if tv_all is not None:
            Ks, Hs, hs = (a[k0 : k0 + L] for a in tv_all)
        elif last:  # exact finite-horizon policy (cost-to-go zero at N)
            Ks, Hs, hs = _tv_policy(
                Az, Bz, extras["Qz"], extras["Sz"], extras["R"], q[k0:], np.zeros((nz, nz)), np.zeros(nz)
            )
        else:  # stationary policy; the costate p carries the rest of the horizon (exact when unconstrained)
            Ks = np.broadcast_to(extras["K"], (L, m, nz))
            Hs = np.broadcast_to(extras["H"], (L, m, m))
            hs = pz[k0 + 1 : k0 + L + 1] @ extras["Hb"].T
        X0 = x_unc[k0 : k0 + L + 1].T
        args = (x_cur, up1, up2, Ks, Hs, hs, u_unc[k0 : k0 + L].T, X0)
        Uw, Xw, status, ok = fns[L].solve(*args)
        if ok and solver == "osqp" and _window_violation(Uw, up1, up2, U, V, Acc) > 1e-10:
            Uw, Xw, status, ok = fns[L].solve(*args, tight=True)  # polishing did not find the active set
            refined += 1
        statuses[status] = statuses.get(status, 0) + 1
        if not ok or Uw is None or not np.all(np.isfinite(Uw)):
            raise DesignError(
                f"the {solver} QP of window {nwin} (samples {k0}..{k0 + L}) failed with status {status!r}; "
                f"try limits['qp_solver'] = 'osqp', a longer preview, or looser limits"
            )
        u[k0 : k0 + keep] = Uw[:, :keep].T
        x_cur = Xw[:, keep]
        up1 = u[k0 + keep - 1]
        up2 = u[k0 + keep - 2] if keep >= 2 else (u[k0 - 1] if k0 >= 1 else np.zeros(m))
        k0 += keep
        nwin += 1
    viol_before = limit_violation(u, bounds, Ts)
    u_fixed = _repair(u, U, V, Acc)
    info = {
        "algorithm": "windowed CasADi Opti('conic') QP, terminal cost = unconstrained cost-to-go",
        "qp_solver": solver,
        "solver_status": statuses,
        "window": int(window),
        "preview": int(preview),
        "preview_from_decay_radius": rho,
        "windows": int(nwin),
        "windows_resolved_tight": int(refined),
        "objective": "completed square around the LQ policy (stationary Riccati + exact costate; exact "
        "time-varying policy in the last window)" if P is not None else "completed square, time-varying policy",
        "violation_before_repair": viol_before,
        "repair_max_change": float(np.abs(u_fixed - u).max()),
    }
    return u_fixed, info


# --------------------------------------------------------------------------------------------------
# drive limits, whole horizon: CasADi stage formulation, primal-dual interior point with one Riccati
# recursion per iteration (qp_solver = "riccati_ipm")
# --------------------------------------------------------------------------------------------------

IPM_TOL_STAT = 1e-9  # reduced gradient of the Lagrangian, relative to its larger part (cost or bounds)
IPM_TOL_GAP = 1e-10  # duality gap sum(lam * t), relative to the objective (cost exact to this fraction)
IPM_TOL_PRIMAL = 1e-9  # rows D w + t - 1, in units of the bound
IPM_MAX_ITER = 100  # 15-25 iterations are typical from 300 to 120,000 samples
# the NumPy re-check of the result (plain model, docstring cost): looser than the solver's own tolerances by
# the rounding of a second, differently ordered evaluation, far below anything that changes the drive
CHECK_TOL_STAT = 1e-6
CHECK_TOL_GAP = 1e-8
CHECK_TOL_COST = 1e-8
CHECK_TOL_VIOLATION = 1e-9
_IPM_STATUS = {0: "converged", 1: "iteration limit", 2: "Newton matrix not positive definite", 3: "non-finite values"}


@dataclass(frozen=True)
class _StageQP:
    """Stage data of the constrained drive QP, taken from the CasADi stage Functions (:func:`_stage_qp`).

    ``w_k = [z_k; u_k]`` with ``z_k = [x_k; u_{k-1}; u_{k-2}]`` (as many lags as the cost and the bounds use):
    ``z_{k+1} = AB w_k``, stage cost ``0.5 w' H w + (Hwr r_k)' w + 0.5 r_k' Hrr r_k`` (= J_k / 2) and bound rows
    ``-1 <= D w_k <= 1`` (each row divided by its bound), row ``i`` being ``rows[i] = (kind, channel)``.
    """

    functions: tuple
    AB: np.ndarray
    H: np.ndarray
    Hwr: np.ndarray
    Hrr: np.ndarray
    D: np.ndarray
    rows: tuple
    n_lag: int


def _stage_qp(A, B, C, W, lam, mu, bounds, Ts):
    """The constrained drive QP stage by stage as CasADi Functions, and the matrices the solver needs.

    ``stage_dynamics(z, u) -> z_next``, ``stage_cost(z, u, r) -> l`` (half the summand of J in the module
    docstring) and ``stage_constraints(z, u) -> g`` (drive, first and second difference over their bounds,
    docs/methods.md §4.2 with bounds) are defined once; ``AB``, ``H``, ``Hwr``, ``Hrr`` and ``D`` are their
    Jacobians and Hessians (exact: the Functions are checked to be linear / quadratic).
    """
    import casadi as ca

    n, m = B.shape
    p = C.shape[0]
    U, V, Acc = _bound_steps(bounds, Ts)
    n_lag = 2 if Acc is not None else (1 if (V is not None or mu > 0.0) else 0)
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    r = ca.SX.sym("r", p)
    lags = [ca.SX.sym(f"u_lag{j + 1}", m) for j in range(n_lag)]  # u_{k-1}, u_{k-2}
    z = ca.vertcat(x, *lags)
    z_next = ca.vertcat(ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u), *([u] + lags)[:n_lag])
    e = ca.mtimes(ca.DM(C), x) - r
    du = u - lags[0] if n_lag else u  # mu > 0 implies a lag
    cost = 0.5 * (ca.bilin(ca.DM(W), e, e) + lam * ca.sumsqr(u) + mu * ca.sumsqr(du))
    g, rows = [], []
    for kind, b in (("displacement", U), ("velocity", V), ("acceleration", Acc)):
        for i in range(m if b is not None else 0):
            if not np.isfinite(b[i]):
                continue
            if kind == "displacement":
                expr = u[i]
            elif kind == "velocity":
                expr = u[i] - lags[0][i]
            else:
                expr = u[i] - 2 * lags[0][i] + lags[1][i]
            g.append(expr / float(b[i]))
            rows.append((kind, i))
    fns = (
        ca.Function("stage_dynamics", [z, u], [z_next], ["z", "u"], ["z_next"]),
        ca.Function("stage_cost", [z, u, r], [cost], ["z", "u", "r"], ["l"]),
        ca.Function("stage_constraints", [z, u], [ca.vertcat(*g)], ["z", "u"], ["g"]),
    )
    # the solver's matrices, from the Functions (not from the expressions above)
    nz = n + n_lag * m
    zs, us, rs = ca.SX.sym("z", nz), ca.SX.sym("u", m), ca.SX.sym("r", p)
    w = ca.vertcat(zs, us)
    zn, lk, gk = fns[0](zs, us), fns[1](zs, us, rs), fns[2](zs, us)
    for expr, var, linear, name in ((zn, w, True, "stage_dynamics"), (gk, w, True, "stage_constraints"),
                                    (lk, ca.vertcat(w, rs), False, "stage_cost")):
        if not (ca.is_linear(expr, var) if linear else ca.is_quadratic(expr, var)):
            raise DesignError(f"{name} is not {'linear' if linear else 'quadratic'} in its arguments; the "
                              f"constrained feed-forward QP needs LTI dynamics, a quadratic cost and linear bounds")
    grad = ca.gradient(lk, w)
    data = ca.Function("stage_qp_data", [zs, us, rs], [
        ca.jacobian(zn, w), ca.hessian(lk, w)[0], ca.jacobian(grad, rs), ca.hessian(lk, rs)[0], ca.jacobian(gk, w),
    ])
    AB, H, Hwr, Hrr, D = (np.array(ca.DM(v), dtype=float) for v in data(np.zeros(nz), np.zeros(m), np.zeros(p)))
    return _StageQP(functions=fns, AB=AB, H=0.5 * (H + H.T), Hwr=Hwr, Hrr=0.5 * (Hrr + Hrr.T), D=D,
                    rows=tuple(rows), n_lag=n_lag)


def _riccati_ipm_loops(AB, cp, ci, H, g, D, dp, di, c0, w, lam, t, tol_p, tol_stat, tol_gap, max_iter, hist):
    """Primal-dual interior point (Mehrotra predictor-corrector) over the whole horizon for

        min  sum_k 0.5 w_k' H w_k + g_k' w_k + c0,   w_k = [z_k; u_k],  z_{k+1} = AB w_k,  -1 <= D w_k <= 1,

    z_0 = w[0, :nz] fixed; one backward Riccati factorisation per iteration, shared by the predictor and the
    corrector (Rao, Wright & Rawlings 1998; the HPIPM scheme). Compiled with numba (:func:`_ipm_kernel`).

    ``w`` (N, ns): a start consistent with the dynamics, overwritten by the result; ``lam``, ``t``
    (N, 2 nr): multipliers and slacks of ``[D; -D] w + t = 1`` (start and result, both > 0). ``cp, ci``: the
    nonzero rows of AB per column (compressed columns), ``dp, di``: the nonzero columns of D per row.
    ``hist`` (max_iter + 1, 5) receives per iteration: largest reduced gradient of the Lagrangian, its scale
    (the larger of its cost and bound parts, at least the gradient at the start), primal residual, duality
    gap, objective. Returns ``(status, iterations)``, status a key of _IPM_STATUS.

    The Newton system of an iteration is the LQ problem with stage Hessian ``H + D' diag(lam/t) D``
    (summed over both sides of each row) and a modified gradient; eliminating the slacks and multipliers
    leaves the block-tridiagonal KKT system that the Riccati recursion factorises in O(N (nz + nu)^3). The
    iterates stay on the dynamics (steps along the linearised dynamics are exact), so no costate is
    carried; the reduced gradient for the stopping test is one backward costate sweep.

    Long horizons are memory-bound, so an iteration is five passes over the stages (two of them fused with
    the previous iteration's update and with the factorisation), and the slack and multiplier steps are
    recomputed from the primal steps ``dwa`` (predictor) and ``dw`` (corrector) instead of being stored.
    """
    N, ns = w.shape
    nz = AB.shape[0]
    nu = ns - nz
    nr = D.shape[0]
    nc = 2 * nr * N
    K = np.empty((N, nu, nz))
    Hi = np.empty((N, nu, nu))
    kff = np.empty((N, nu))
    rho = np.empty((N, ns))  # H w + g + D' (lam_hi - lam_lo): gradient of the Lagrangian
    rp = np.empty((N, 2 * nr))  # [D; -D] w + t - 1
    dwa = np.empty((N, ns))
    dw = np.empty((N, ns))
    P = np.zeros((nz, nz))
    PAB = np.empty((nz, ns))
    M = np.empty((ns, ns))
    Lc = np.zeros((nu, nu))
    y = np.empty(nu)
    pv = np.empty(nz)
    pJ = np.empty(nz)
    pn = np.empty(nz)
    pnJ = np.empty(nz)
    gk = np.empty(nu)
    dz = np.empty(nz)
    rhoJ = np.empty(ns)
    gt = np.empty(ns)
    da = np.empty(nr)  # D dwa_k
    dd = np.empty(nr)  # D dw_k
    rck = np.empty(2 * nr)
    dtk = np.empty(2 * nr)
    dlk = np.empty(2 * nr)
    alpha = 0.0
    sigma_mu = 0.0
    scale0 = 0.0
    for it in range(max_iter + 1):
        # pass 1 (backward): the previous iteration's step, residuals, reduced gradients (pi_N = 0)
        f = c0
        gap = 0.0
        res_p = 0.0
        res_d = 0.0
        scale = 0.0
        pv[:] = 0.0
        pJ[:] = 0.0
        for k in range(N - 1, -1, -1):
            if it > 0:
                for r in range(nr):
                    sa = 0.0
                    sc = 0.0
                    for q in range(dp[r], dp[r + 1]):
                        sa += D[r, di[q]] * dwa[k, di[q]]
                        sc += D[r, di[q]] * dw[k, di[q]]
                    da[r] = sa
                    dd[r] = sc
                for r in range(2 * nr):
                    sgn = 1.0 if r < nr else -1.0
                    dta = -rp[k, r] - sgn * da[r % nr]
                    dla = -lam[k, r] - lam[k, r] * dta / t[k, r]
                    rc = lam[k, r] * t[k, r] - sigma_mu + dla * dta
                    dtc = -rp[k, r] - sgn * dd[r % nr]
                    dlc = (-rc - lam[k, r] * dtc) / t[k, r]
                    t[k, r] += alpha * dtc
                    lam[k, r] += alpha * dlc
                for i in range(ns):
                    w[k, i] += alpha * dw[k, i]
            for i in range(ns):
                s = g[k, i]
                for j in range(ns):
                    s += H[i, j] * w[k, j]
                rhoJ[i] = s
                rho[k, i] = s
                f += w[k, i] * (0.5 * (s + g[k, i]))
            for r in range(nr):
                s = 0.0
                for q in range(dp[r], dp[r + 1]):
                    s += D[r, di[q]] * w[k, di[q]]
                rp[k, r] = s + t[k, r] - 1.0
                rp[k, nr + r] = -s + t[k, nr + r] - 1.0
                res_p = max(res_p, abs(rp[k, r]), abs(rp[k, nr + r]))
                ln = lam[k, r] - lam[k, nr + r]
                for q in range(dp[r], dp[r + 1]):
                    rho[k, di[q]] += D[r, di[q]] * ln
            for r in range(2 * nr):
                gap += lam[k, r] * t[k, r]
            for i in range(nu):
                s = rho[k, nz + i]
                sJ = rhoJ[nz + i]
                for q in range(cp[nz + i], cp[nz + i + 1]):
                    s += AB[ci[q], nz + i] * pv[ci[q]]
                    sJ += AB[ci[q], nz + i] * pJ[ci[q]]
                res_d = max(res_d, abs(s))
                scale = max(scale, abs(sJ), abs(s - sJ))
            for i in range(nz):
                s = rho[k, i]
                sJ = rhoJ[i]
                for q in range(cp[i], cp[i + 1]):
                    s += AB[ci[q], i] * pv[ci[q]]
                    sJ += AB[ci[q], i] * pJ[ci[q]]
                pn[i] = s
                pnJ[i] = sJ
            pv[:] = pn
            pJ[:] = pnJ
        if it == 0:
            scale0 = scale  # the gradient at the start: the floor of the scale (inactive bounds: both parts -> 0)
        scale = max(scale, scale0)
        hist[it, 0] = res_d
        hist[it, 1] = scale
        hist[it, 2] = res_p
        hist[it, 3] = gap
        hist[it, 4] = f
        if not (np.isfinite(res_d) and np.isfinite(scale) and np.isfinite(gap) and np.isfinite(f)):
            return 3, it
        if res_d <= tol_stat * scale and res_p <= tol_p and gap <= tol_gap * abs(f):
            return 0, it
        if it == max_iter:
            return 1, it
        mu = gap / nc
        for phase in range(2):
            # passes 2 and 4 (backward): Riccati factorisation (phase 0 only, P_N = 0) and the feed-forward
            # terms of the Newton step for the complementarity target rc (phase 0: affine scaling, lam t;
            # phase 1: centring + second-order term, lam t - sigma mu + dla dta)
            P[:, :] = 0.0
            pv[:] = 0.0
            for k in range(N - 1, -1, -1):
                if phase == 0:
                    for j in range(ns):  # PAB = P AB
                        for i in range(nz):
                            PAB[i, j] = 0.0
                        for q in range(cp[j], cp[j + 1]):
                            a = AB[ci[q], j]
                            for i in range(nz):
                                PAB[i, j] += P[i, ci[q]] * a
                    for i in range(ns):  # M = H + AB' P AB + D' diag(lam/t) D
                        for j in range(i, ns):
                            s = H[i, j]
                            for q in range(cp[i], cp[i + 1]):
                                s += AB[ci[q], i] * PAB[ci[q], j]
                            M[i, j] = s
                    for r in range(nr):
                        wr = lam[k, r] / t[k, r] + lam[k, nr + r] / t[k, nr + r]
                        for qa in range(dp[r], dp[r + 1]):
                            a = di[qa]
                            dwr = D[r, a] * wr
                            for qb in range(dp[r], dp[r + 1]):
                                if di[qb] >= a:
                                    M[a, di[qb]] += dwr * D[r, di[qb]]
                    for i in range(ns):
                        for j in range(i):
                            M[i, j] = M[j, i]
                    for i in range(nu):  # Cholesky of Huu, then Huu^-1
                        for j in range(i + 1):
                            s = M[nz + i, nz + j]
                            for q in range(j):
                                s -= Lc[i, q] * Lc[j, q]
                            if i == j:
                                if not s > 0.0:
                                    return 2, it
                                Lc[i, i] = np.sqrt(s)
                            else:
                                Lc[i, j] = s / Lc[j, j]
                    for c in range(nu):
                        for i in range(nu):
                            s = 1.0 if i == c else 0.0
                            for q in range(i):
                                s -= Lc[i, q] * y[q]
                            y[i] = s / Lc[i, i]
                        for i in range(nu - 1, -1, -1):
                            s = y[i]
                            for q in range(i + 1, nu):
                                s -= Lc[q, i] * Hi[k, q, c]
                            Hi[k, i, c] = s / Lc[i, i]
                    for i in range(nu):  # K = -Huu^-1 Huz
                        for j in range(nz):
                            s = 0.0
                            for q in range(nu):
                                s -= Hi[k, i, q] * M[nz + q, j]
                            K[k, i, j] = s
                    for i in range(nz):  # P = Hzz + Huz' K
                        for j in range(i, nz):
                            s = M[i, j]
                            for q in range(nu):
                                s += M[nz + q, i] * K[k, q, j]
                            P[i, j] = s
                            P[j, i] = s
                else:
                    for r in range(nr):
                        s = 0.0
                        for q in range(dp[r], dp[r + 1]):
                            s += D[r, di[q]] * dwa[k, di[q]]
                        da[r] = s
                for r in range(2 * nr):
                    if phase == 0:
                        rck[r] = lam[k, r] * t[k, r]
                    else:
                        dta = -rp[k, r] - (da[r] if r < nr else -da[r - nr])
                        dla = -lam[k, r] - lam[k, r] * dta / t[k, r]
                        rck[r] = lam[k, r] * t[k, r] - sigma_mu + dla * dta
                for i in range(ns):
                    gt[i] = rho[k, i]
                for r in range(nr):
                    v = (lam[k, r] * rp[k, r] - rck[r]) / t[k, r]
                    v -= (lam[k, nr + r] * rp[k, nr + r] - rck[nr + r]) / t[k, nr + r]
                    for q in range(dp[r], dp[r + 1]):
                        gt[di[q]] += D[r, di[q]] * v
                for i in range(nu):
                    s = gt[nz + i]
                    for q in range(cp[nz + i], cp[nz + i + 1]):
                        s += AB[ci[q], nz + i] * pv[ci[q]]
                    gk[i] = s
                for i in range(nu):
                    s = 0.0
                    for q in range(nu):
                        s -= Hi[k, i, q] * gk[q]
                    kff[k, i] = s
                for i in range(nz):
                    s = gt[i]
                    for q in range(cp[i], cp[i + 1]):
                        s += AB[ci[q], i] * pv[ci[q]]
                    for q in range(nu):
                        s += K[k, q, i] * gk[q]
                    pn[i] = s
                pv[:] = pn
            # passes 3 and 5 (forward): the step along the linearised dynamics from dz_0 = 0, the largest
            # step keeping t, lam > 0, and (phase 0) the sums giving the complementarity after the step
            dst = dwa if phase == 0 else dw
            dz[:] = 0.0
            amax = 1.0
            s1 = 0.0
            s2 = 0.0
            for k in range(N):
                for i in range(nz):
                    dst[k, i] = dz[i]
                for i in range(nu):
                    s = kff[k, i]
                    for j in range(nz):
                        s += K[k, i, j] * dz[j]
                    dst[k, nz + i] = s
                for i in range(nz):
                    dz[i] = 0.0
                for j in range(ns):
                    for q in range(cp[j], cp[j + 1]):
                        dz[ci[q]] += AB[ci[q], j] * dst[k, j]
                for r in range(nr):
                    s = 0.0
                    for q in range(dp[r], dp[r + 1]):
                        s += D[r, di[q]] * dst[k, di[q]]
                    dtk[r] = -rp[k, r] - s
                    dtk[nr + r] = -rp[k, nr + r] + s
                    if phase == 1:
                        sa = 0.0
                        for q in range(dp[r], dp[r + 1]):
                            sa += D[r, di[q]] * dwa[k, di[q]]
                        da[r] = sa
                for r in range(2 * nr):
                    if phase == 0:
                        rc = lam[k, r] * t[k, r]
                    else:
                        dta = -rp[k, r] - (da[r] if r < nr else -da[r - nr])
                        dla = -lam[k, r] - lam[k, r] * dta / t[k, r]
                        rc = lam[k, r] * t[k, r] - sigma_mu + dla * dta
                    dlk[r] = (-rc - lam[k, r] * dtk[r]) / t[k, r]
                    if dtk[r] < 0.0:
                        amax = min(amax, -t[k, r] / dtk[r])
                    if dlk[r] < 0.0:
                        amax = min(amax, -lam[k, r] / dlk[r])
                    if phase == 0:
                        s1 += lam[k, r] * dtk[r] + t[k, r] * dlk[r]
                        s2 += dlk[r] * dtk[r]
            if phase == 0:
                mu_aff = (gap + amax * s1 + amax * amax * s2) / nc
                sigma_mu = (max(mu_aff, 0.0) / mu) ** 3 * mu
            else:
                alpha = min(1.0, 0.995 * amax)
    return 1, max_iter


@functools.cache
def _ipm_kernel():
    """:func:`_riccati_ipm_loops` compiled with numba on first use (machine code cached on disk), so that
    numba is imported only when a constrained drive is designed."""
    try:
        import numba as nb
    except ImportError as exc:  # pragma: no cover - numba is a declared dependency
        raise ImportError(
            "the constrained feed-forward needs numba (a dependency of studio): pip install numba"
        ) from exc
    return nb.njit(cache=True, nogil=True)(_riccati_ipm_loops)


def _compressed(M, axis):
    """Index pointer and indices of the nonzeros of M by column (axis 0) or by row (axis 1)."""
    outer, inner = np.nonzero(M.T if axis == 0 else M)
    ptr = np.concatenate([[0], np.cumsum(np.bincount(outer, minlength=M.shape[1 - axis]))])
    return ptr.astype(np.int64), inner.astype(np.int64)


def _qp_check(A, B, C, W, r, x0, lam, mu, bounds, Ts, u, rows, nu_hi, nu_lo):
    """Re-check a constrained drive in NumPy, independently of the solver and of the stage formulation.

    From the plain model and the docstring cost: the gradient of J/2 in u by the adjoint recursion
    ``psi_k = C' W e_k + A' psi_{k+1}`` (``dJ/2 / du_k = B' psi_{k+1} + lam u_k + mu (du_k - du_{k+1})``),
    plus the bound multipliers ``nu_hi, nu_lo >= 0`` (N, rows) mapped through the difference operators,
    must vanish (stationarity, relative to the larger of the two parts and of the gradient at u = 0); the
    complementarity
    ``sum nu_hi (1 - g/b) + nu_lo (1 + g/b)`` with the bound rows g recomputed from u is the duality gap
    (relative to J/2); and the bounds must hold. Returns the figures and J.
    """
    N = r.shape[0]
    n, m = B.shape

    def gradient(u):
        e = _lti_run(A, B, u, x0)[:N] @ C.T - r
        s = _lti_run(A.T, np.eye(n), (e @ W @ C)[::-1], np.zeros(n))  # s[j] = psi_{N-j}
        du = np.diff(np.vstack([np.zeros((1, m)), u]), axis=0)
        du_next = np.vstack([du[1:], np.zeros((1, m))])
        return s[:N][::-1] @ B + lam * u + mu * (du - du_next), e

    grad, e = gradient(u)
    grad0 = float(np.abs(gradient(np.zeros_like(u))[0]).max())  # scale floor: both parts vanish when inactive
    U, V, Acc = _bound_steps(bounds, Ts)
    step = {"displacement": U, "velocity": V, "acceleration": Acc}
    up = np.vstack([np.zeros((2, m)), u])
    val = {"displacement": u, "velocity": up[2:] - up[1:-1], "acceleration": up[2:] - 2 * up[1:-1] + up[:-2]}
    term = np.zeros((N, m))
    gap = 0.0
    for j, (kind, i) in enumerate(rows):
        b = step[kind][i]
        nu = (nu_hi[:, j] - nu_lo[:, j]) / b
        if kind == "displacement":
            term[:, i] += nu
        elif kind == "velocity":
            term[:, i] += nu - np.r_[nu[1:], 0.0]
        else:
            term[:, i] += nu - 2.0 * np.r_[nu[1:], 0.0] + np.r_[nu[2:], 0.0, 0.0]
        g = val[kind][:, i] / b
        gap += float(np.sum(nu_hi[:, j] * (1.0 - g) + nu_lo[:, j] * (1.0 + g)))
    J, _ = _stats(u, e, r, W, lam, mu)
    scale = max(float(np.abs(grad).max()), float(np.abs(term).max()), grad0, 1e-300)
    return {
        "stationarity_relative": float(np.abs(grad + term).max() / scale),
        "duality_gap_relative": float(gap / max(0.5 * J, 1e-300)),
        "multipliers_nonnegative": bool(np.all(nu_hi >= 0.0) and np.all(nu_lo >= 0.0)),
        "violation": limit_violation(u, bounds, Ts),
    }, J


def _riccati_ipm(A, B, C, W, r, x0, lam, mu, bounds, Ts):
    """Constrained optimum over the whole horizon (docs/methods.md §4.2 with bounds); returns u (N, m), info.

    The stage is formulated once in CasADi (:func:`_stage_qp`); the interior point runs on the matrices
    taken from it (:func:`_riccati_ipm_loops`), from ``u = 0`` (feasible: the rig at rest). A result is
    accepted only if the solver reports convergence AND the NumPy re-check (:func:`_qp_check`) confirms it;
    otherwise :class:`DesignError`. Round-off violations of the bounds (~1e-16 of a bound) are removed by
    :func:`_repair` and the change reported.
    """
    N = r.shape[0]
    n, m = B.shape
    st = _stage_qp(A, B, C, W, lam, mu, bounds, Ts)
    nz = st.AB.shape[0]
    ns = nz + m
    nr = st.D.shape[0]
    z0 = np.concatenate([x0, np.zeros(st.n_lag * m)])
    g = np.ascontiguousarray(r @ st.Hwr.T)
    c0 = 0.5 * float(np.einsum("ki,ij,kj->", r, st.Hrr, r))
    w = np.zeros((N, ns))
    w[:, :nz] = _lti_run(st.AB[:, :nz], st.AB[:, nz:], np.zeros((N, m)), z0)[:N]  # free response, u = 0
    Dw = w @ st.D.T
    t = np.hstack([1.0 - Dw, 1.0 + Dw])
    grad0 = float(np.abs(w @ st.H + g).max())
    lam0 = grad0 / np.abs(st.D).max(axis=1)  # per row: multipliers of the size that balances the gradient
    info = {
        "algorithm": "primal-dual interior point (Mehrotra predictor-corrector) over the whole horizon, one "
        "Riccati recursion per iteration",
        "qp_solver": "riccati_ipm",
        "formulation": "CasADi Functions " + ", ".join(f.name() for f in st.functions) + "; matrices by "
        "jacobian/hessian",
        "stage": {"states": int(nz), "inputs": int(m), "bound_rows": int(nr), "lags": int(st.n_lag)},
        "tolerances": {"stationarity": IPM_TOL_STAT, "duality_gap": IPM_TOL_GAP, "primal": IPM_TOL_PRIMAL},
    }
    if not grad0 > 0.0:  # zero gradient at u = 0 (zero target from rest): u = 0 is the optimum
        u = np.zeros((N, m))
        nu_hi = nu_lo = np.zeros((N, nr))
        f0 = c0 + float(np.sum(0.5 * np.einsum("ki,ij,kj->k", w, st.H, w) + np.sum(g * w, axis=1)))
        status, it, hist = 0, 0, np.array([[0.0, 0.0, 0.0, 0.0, f0]])
    else:
        lamv = np.tile(lam0, 2) / t
        hist = np.zeros((IPM_MAX_ITER + 1, 5))
        cp, ci = _compressed(st.AB, 0)
        dp, di = _compressed(st.D, 1)
        status, it = _ipm_kernel()(st.AB, cp, ci, st.H, g, st.D, dp, di, c0, w, lamv, t, IPM_TOL_PRIMAL,
                                   IPM_TOL_STAT, IPM_TOL_GAP, IPM_MAX_ITER, hist)
        status, it = int(status), int(it)
        u = np.ascontiguousarray(w[:, nz:])
        nu_hi, nu_lo = lamv[:, :nr], lamv[:, nr:]
    last = hist[it]
    info.update(
        status=_IPM_STATUS.get(status, f"status {status}"),
        iterations=it,
        residuals={
            "stationarity_relative": float(last[0] / last[1]) if last[1] > 0 else float(last[0]),
            "primal": float(last[2]),
            "duality_gap_relative": float(last[3] / last[4]) if last[4] > 0 else float(last[3]),
        },
        duality_gap_history=[float(v) for v in hist[: it + 1, 3]],
    )
    remedy = ("loosen the limits, raise reg / reg_rate, or try the windowed QP (limits['qp_solver'] = 'osqp')")
    if status != 0 or not np.all(np.isfinite(u)):
        raise DesignError(
            f"the interior-point QP of the constrained drive stopped after {it} iterations with status "
            f"{info['status']!r} (residuals {info['residuals']}); {remedy}"
        )
    check, J = _qp_check(A, B, C, W, r, x0, lam, mu, bounds, Ts, u, st.rows, nu_hi, nu_lo)
    check["cost_mismatch_relative"] = float(abs(J - 2.0 * last[4]) / max(J, 1e-300))
    info["check"] = check
    failed = [
        name for name, bad in (
            ("stationarity", not check["stationarity_relative"] <= CHECK_TOL_STAT),
            ("duality gap", not check["duality_gap_relative"] <= CHECK_TOL_GAP),
            ("multiplier signs", not check["multipliers_nonnegative"]),
            ("bounds", not max(check["violation"].values()) <= CHECK_TOL_VIOLATION),
            ("cost of the CasADi stage formulation", not check["cost_mismatch_relative"] <= CHECK_TOL_COST),
        ) if bad
    ]
    if failed:
        raise DesignError(
            f"the interior-point QP reported convergence, but the NumPy re-check of its drive fails on "
            f"{', '.join(failed)} ({check}); {remedy}"
        )
    U, V, Acc = _bound_steps(bounds, Ts)
    u_fixed = _repair(u, U, V, Acc) if max(check["violation"].values()) > 0.0 else u
    info["violation_before_repair"] = check["violation"]
    info["repair_max_change"] = float(np.abs(u_fixed - u).max())
    return u_fixed, info


def _constrained_qp(A, B, C, W, r, x0, lam, mu, bounds, opts, Ts, unc):
    """Drive under bounds: the whole-horizon interior point (default) or the windowed CasADi QP."""
    if opts["qp_solver"] == "riccati_ipm":
        return _riccati_ipm(A, B, C, W, r, x0, lam, mu, bounds, Ts)
    return _windowed_qp(A, B, C, W, r, x0, lam, mu, bounds, opts, Ts, unc)


# --------------------------------------------------------------------------------------------------
# zeros (report)
# --------------------------------------------------------------------------------------------------


def _invariant_zeros(A, B, C):
    from studio.structure import invariant_zeros

    return np.asarray(invariant_zeros(A, B, C), dtype=complex)


def classify_zero(z: complex, *, tol_unit: float = 1e-6, near: float = 0.05) -> str:
    """Class of a sampled zero: ``"unit_circle_dc"`` (z = 1), ``"unit_circle_nyquist"`` (z = -1),
    ``"unit_circle"``, ``"near_unit_circle"`` (| |z| - 1 | < near), ``"unstable"`` or ``"stable"``."""
    a = abs(z)
    if abs(z - 1.0) <= tol_unit:
        return "unit_circle_dc"
    if abs(z + 1.0) <= tol_unit:
        return "unit_circle_nyquist"
    if abs(a - 1.0) <= tol_unit:
        return "unit_circle"
    if abs(a - 1.0) < near:
        return "near_unit_circle"
    return "unstable" if a > 1.0 else "stable"


def _zeros_report(A, B, C):
    try:
        zs = _invariant_zeros(A, B, C)
    except Exception as exc:  # noqa: BLE001 - the report states why zeros are missing
        return {"error": f"{type(exc).__name__}: {exc}"}
    zs = sorted(zs, key=lambda z: (abs(z), z.real, z.imag))
    return [
        {"re": float(z.real), "im": float(z.imag), "modulus": float(abs(z)), "class": classify_zero(z)}
        for z in zs
    ]


def _rms(x, axis=0):
    return np.sqrt(np.mean(np.square(x), axis=axis))


# --------------------------------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------------------------------


#: ``auto`` plays the exact stable inversion only while its drive stays within these factors of the regularised
#: LQ drive for the same target (RMS, peak): beyond them the exactness of the inverse is paid in drive
INFLATION_RMS = 1.25
INFLATION_PEAK = 1.5


def _drive_report(u: np.ndarray, Ts: float | None) -> DriveStats:
    """RMS, peak, stroke per drive, and the fraction of its power above the evaluation band (content a rig's
    actuator must produce but the tracking is not judged on; studio.comfort.default_band)."""
    rms, peak, stroke = _floats(_rms(u)), _floats(np.abs(u).max(axis=0)), _floats(u.max(axis=0) - u.min(axis=0))
    if Ts and u.shape[0] >= 64:
        import scipy.signal

        from .comfort import default_band

        lo, hi = default_band(Ts)
        f, P = scipy.signal.welch(u, fs=1.0 / Ts, nperseg=min(1024, u.shape[0]), axis=0)
        total = np.maximum(P.sum(axis=0), 1e-300)
        return DriveStats(rms=rms, peak=peak, stroke=stroke, band=(lo, hi),
                          power_above_band=_floats(P[f > hi].sum(axis=0) / total))
    return DriveStats(rms=rms, peak=peak, stroke=stroke)


def _choose_method(method, A, B, C, bounds, reg):
    n, m = B.shape
    p = C.shape[0]
    if method != "auto":
        return method, "requested"
    if bounds:
        return "constrained_qp", "drive limits given"
    if p != m:
        return "lq_tracking", f"non-square model (p = {p} > m = {m})" if p > m else f"p = {p} < m = {m}"
    try:
        d, Cs, Ds = vector_relative_degree(A, B, C)
    except StructureError as exc:
        return "lq_tracking", f"square inverse unavailable: {exc}"
    if np.linalg.cond(Ds) > 1e12:
        return "lq_tracking", "square model with singular decoupling matrix"
    Ainv = (np.eye(n) - B @ np.linalg.solve(Ds, Cs)) @ A
    a = np.abs(np.linalg.eigvals(Ainv))
    band = max(TOL_UNIT, math.sqrt(reg))
    if np.any(np.abs(a - 1.0) <= band):
        return "lq_tracking", (
            f"square model with zeros on or within {band:.3g} of the unit circle (no usable dichotomy): "
            f"regularised optimum (docs/methods.md §4.3 (b))"
        )
    return "stable_inversion", "square model, zeros off the unit circle"


def _stats(u, e, r, W, lam, mu):
    m = u.shape[1]
    du = np.diff(np.vstack([np.zeros((1, m)), u]), axis=0)
    rr = _rms(r)
    J = float(np.einsum("ki,ij,kj->", e, W, e) + lam * np.sum(u * u) + mu * np.sum(du * du))
    rel = [float(a / b) if b > 0 else float(a) for a, b in zip(_rms(e), rr)]
    return J, rel


def feedforward(
    plant: DiscretePlant,
    r: ArrayLike,
    *,
    method: str = "auto",
    weights: ArrayLike | None = None,
    reg: float = 1e-6,
    reg_rate: float = 0.0,
    x0: ArrayLike | None = None,
    limits: LimitsSpec | Mapping[str, Any] | None = None,
    qp: QPOptions | None = None,
) -> Drive:
    """Design the feed-forward drive that makes the model track ``r`` (docs/paper.md step 2; docs/methods.md §4).

    Parameters
    ----------
    plant : object with A (n, n), B (n, m), C (p, n), optional D (must be 0) and Ts
        Discrete-time model, e.g. :class:`studio.discretize.DiscretePlant`.
    r : ndarray, shape (N, p)
        Target output, sampled at the plant's Ts, in the units of the model's outputs.
    method : {"auto", "lq_tracking", "stable_inversion", "constrained_qp"}
        ``"auto"``: ``"constrained_qp"`` if limits are given; else ``"stable_inversion"`` for a square
        model whose zeros are off the unit circle; else ``"lq_tracking"`` (non-square models, or zeros on
        the unit circle, where the regularised optimum is the remedy of docs/methods.md §4.3 (b)).
    weights : None, (p,) or (p, p)
        Output weight W; default ``diag(1 / var(r_i))`` (a zero-variance channel gets a large weight).
    reg, reg_rate : float
        Dimensionless regularisation of drive and drive rate; ``lam = reg * g**2``, ``mu = reg_rate * g**2``
        with ``g = peak_gain(A, B, W^(1/2) C)``. "stable_inversion" uses no regularisation, except that
        zeros on the unit circle are moved radially by ``eps = sqrt(reg)`` (docs/methods.md §4.3 (c)).
    x0 : None or (n,)
        Initial model state (zeros by default).
    limits : None, studio.problem.LimitsSpec or mapping
        Drive bounds, see :func:`normalize_limits` (displacement, velocity, acceleration; a mapping may also
        hold the options qp_solver, window, preview).
    qp : studio.problem.QPOptions, optional
        The QP options beside typed ``limits`` (default ``QPOptions()``).

    Returns
    -------
    Drive
        ``u_ff`` (N, m), ``x_d`` (N, n) with ``x_d[0] = x0``, ``y_d = x_d C'`` (the model simulated under
        ``u_ff``: the residual in the report is measured, not assumed), method, report.

    Raises
    ------
    DimensionError, TargetError, StructureError, DesignError
    """
    A, B, C, Ts = _plant_matrices(plant)
    n, m = B.shape
    p = C.shape[0]
    r = _target(r, p)
    N = r.shape[0]
    if N < 2:
        raise TargetError(f"target r has {N} sample(s); at least 2 are needed (got shape {r.shape})")
    if x0 is None:
        x0 = np.zeros(n)
    else:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (n,):
            raise DimensionError(f"x0 has shape {np.shape(x0)}, expected ({n},)")
        if not np.all(np.isfinite(x0)):
            raise DimensionError("x0 contains NaN or inf")
    for name, val in (("reg", reg), ("reg_rate", reg_rate)):
        if isinstance(val, bool) or not (isinstance(val, (int, float, np.floating)) and np.isfinite(val) and val >= 0):
            raise ProblemError(f"{name} must be a finite number >= 0; got {val!r}")
    if method not in METHODS:
        raise ProblemError(f"unknown feed-forward method {method!r}; allowed: {', '.join(METHODS)}")
    bounds, qp_opts = normalize_limits(limits, m, Ts, qp)
    if bounds and method not in ("auto", "constrained_qp"):
        raise ProblemError(f"drive limits are handled by method 'constrained_qp' only, not {method!r}")
    if method == "constrained_qp" and not bounds:
        raise ProblemError("method 'constrained_qp' needs limits (displacement, velocity and/or acceleration)")
    W, w_src = _weights(weights, r)
    Wh = _sqrtm_psd(W)
    g = peak_gain(A, B, Wh @ C)
    if not g > 0:
        raise StructureError("the model has zero gain from drive to weighted outputs; nothing can be tracked")
    lam = float(reg) * g * g
    mu = float(reg_rate) * g * g
    chosen, why = _choose_method(method, A, B, C, bounds, reg)
    if chosen == "stable_inversion" and p != m:
        raise DesignError(
            f"method 'stable_inversion' needs a square model (p = m); this one has p = {p}, m = {m}: "
            f"use method 'lq_tracking' (weighted optimal tracking)"
        )

    extra = {}
    if chosen == "stable_inversion" and method == "auto":
        # measure, do not guess: the exact inverse of a non-minimum-phase model (sampling zeros outside the unit
        # circle, a high relative degree) can ask for a drive far larger than the regularised optimum that
        # tracks as well; a rig engineer would not play that drive
        u_inv, x_ref, info = _stable_inversion(A, B, C, r, x0, math.sqrt(reg))
        u_lq, _, info_lq, _ = unc_lq = _lq_tracking(A, B, C, W, r, x0, lam, mu)
        inflation = {"rms": float(_rms(u_inv).max() / max(_rms(u_lq).max(), 1e-300)),
                     "peak": float(np.abs(u_inv).max() / max(np.abs(u_lq).max(), 1e-300))}
        extra["inflation"] = inflation
        if inflation["rms"] > INFLATION_RMS or inflation["peak"] > INFLATION_PEAK:
            chosen = "lq_tracking"
            unstable = [z for z in _invariant_zeros(A, B, C) if abs(z) > 1.0]
            sampling = [z for z in unstable if z.real < 0 and abs(z.imag) <= 0.1 * abs(z)]
            why = (f"square model with zeros outside the unit circle ({', '.join(f'{z.real:.3g}' for z in unstable)}"
                   + (", sampling zeros: on the negative real axis" if sampling else "")
                   + f"): the exact stable inversion would ask for {inflation['rms']:.2f}x the RMS and "
                   f"{inflation['peak']:.2f}x the peak of the drive of regularised LQ tracking (limits "
                   f"{INFLATION_RMS}x, {INFLATION_PEAK}x), so the regularised optimum is played "
                   f"(docs/methods.md §4.3 (b))")
            u, info = u_lq, info_lq
            lam_used, mu_used = lam, mu
        else:
            u = u_inv
            lam_used = mu_used = 0.0
            why += (f"; its drive is {inflation['rms']:.2f}x the RMS and {inflation['peak']:.2f}x the peak of "
                    f"regularised LQ tracking (below the limits {INFLATION_RMS}x, {INFLATION_PEAK}x)")
        del unc_lq
    elif chosen == "stable_inversion":
        u, x_ref, info = _stable_inversion(A, B, C, r, x0, math.sqrt(reg))
        lam_used = mu_used = 0.0
    else:
        unc = _lq_tracking(A, B, C, W, r, x0, lam, mu)
        u, _, info, _ = unc
        lam_used, mu_used = lam, mu
        if chosen == "constrained_qp":
            x_unc = unc[1][:N]
            J0, rel0 = _stats(u, x_unc @ C.T - r, r, W, lam, mu)
            u, info = _constrained_qp(A, B, C, W, r, x0, lam, mu, bounds, qp_opts, Ts, unc)
            extra["unconstrained"] = {"cost": J0, "residual_relative": rel0}
    x_d = _lti_run(A, B, u, x0)[:N]
    y_d = x_d @ C.T
    e = y_d - r
    J, rel = _stats(u, e, r, W, lam_used, mu_used)
    limits_report = None
    if bounds:
        U, V, Acc = _bound_steps(bounds, Ts)
        up = np.vstack([np.zeros((2, m)), u])
        act = {}
        for key, val, b in (
            ("displacement", u, U),
            ("velocity", up[2:] - up[1:-1], V),
            ("acceleration", up[2:] - 2 * up[1:-1] + up[:-2], Acc),
        ):
            if b is not None:
                act[key] = {
                    "bound": bounds[key].tolist(),
                    "active_samples": np.sum(np.abs(val) >= b * (1 - 1e-7), axis=0).astype(int).tolist(),
                    "peak_fraction": (np.abs(val).max(axis=0) / b).tolist(),
                }
        J0 = extra["unconstrained"]["cost"]
        limits_report = LimitsReport(
            active=act, violation=limit_violation(u, bounds, Ts), cost_unconstrained=J0, cost_constrained=J,
            cost_increase_relative=float((J - J0) / J0) if J0 > 0 else float(J - J0),
            residual_relative_unconstrained=_floats(extra["unconstrained"]["residual_relative"]),
            residual_relative_constrained=_floats(rel),
        )
    report = DriveReport(
        method=chosen, method_reason=why, N=int(N), n=int(n), m=int(m), p=int(p), Ts=Ts,
        weights=DriveWeights(source=w_src, W=W), reg=float(reg), reg_rate=float(reg_rate), lam=lam_used,
        mu=mu_used, peak_gain=g, cost=J,
        residual=Residual(rms=_floats(_rms(e)), relative=_floats(rel), max_abs=_floats(np.abs(e).max(axis=0))),
        drive=_drive_report(u, Ts), zeros=_zeros_report(A, B, C), solver=info,
        stable_inversion_drive_over_lq=extra.get("inflation"), limits=limits_report,
    )
    return Drive(u_ff=u, x_d=x_d, y_d=y_d, method=chosen, report=report)
