"""What sensor noise does to a closed loop, and the bandwidth of a law designed against it (docs/methods.md §9).

A rig's sensors add noise ``n`` to the outputs the controller sees. For the loop of
:func:`studio.loop.closed_loop` (inputs ``[u_ff; r]``) the noise enters exactly like ``-r``: the
controller acts on the measured error ``e_m = y + n - r``. With the plant ``G``, the controller ``K``
(``u_fb = K e_m``) and the feed-forward error ``e_ff = G u_ff - r`` of a run from rest::

    e_m = S_o (e_ff + n),     u = u_ff + K S_o (e_ff + n),     S_o = (I - G K)⁻¹

so one sensitivity carries both sides of the trade-off: a faster law pushes ``|S_o|`` down where ``e_ff``
lives (the target's band: disturbance rejection) and, by the waterbed effect, up elsewhere, where it
amplifies the white noise into the outputs and into the drive's velocity, which a rate-limited actuator
clips. This module owns

* :func:`noise_gains` -- the closed-loop transfer from the sensor noise to the measured error, the true
  output, the drive and the drive velocity of a run of N samples from rest: exact variances from the
  finite-horizon Gramian (:func:`studio.lti.finite_gramian`, by doubling), the stationary ones where they
  exist, and the random walk of a mode on the unit circle (a z = 1 invariant zero meeting the estimator's
  integrator, or the observer's copy of the zeros block): the drive's *wander*;
* :func:`predict_tracking` -- the verifier's figures predicted without simulating noise: the noise-free
  run (the kernels' linear path) plus the expected noise variance of :func:`noise_gains`, with the
  in-band parts from the closed-loop frequency response;
* :func:`design_bandwidth` -- the bandwidth of a law (reaching-law pole Φ, estimator leak λ, observer
  radius; candidates by :func:`bandwidth_candidates`) chosen from the noise level and the target by a
  stated rule; :func:`design_estimator_bandwidth` for law (21)-(22).

Why here and not in :mod:`studio.smc`: the noise gains and the stability of each candidate are
properties of the closed loop, and the one loop builder (:mod:`studio.loop`) sits above the laws; this
module is a design stage beside :mod:`studio.lmi` (which also needs the loop), taking arrays and
numbers, no Problem. Written by hand: python-control's ``dlyap`` gives stationary Gramians only (not the
finite run, nor a loop with a mode on the unit circle), and ``forced_response`` steps one system at a
time in Python.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from .comfort import default_band
from .discretize import readonly
from .errors import DesignError, DimensionError, StructureError
from .frf import frf_of_model
from .kernels import simulate_loops, stack_loops
from .loop import closed_loop
from .lti import finite_gramian
from .smc import CONTROLLER_KINDS, build_controller

if TYPE_CHECKING:
    from .smc import Controller, Surface
    from .structure import CanonicalForm

__all__ = [
    "NoiseGains",
    "noise_gains",
    "finite_gramian",
    "TrackingPrediction",
    "predict_tracking",
    "BandwidthDesign",
    "bandwidth_candidates",
    "design_bandwidth",
    "design_estimator_bandwidth",
    "BANDWIDTH_PHIS",
    "BANDWIDTH_LEAKS",
    "BANDWIDTH_OBSERVER_RADII",
]

#: Φ tried by :func:`bandwidth_candidates` (reaching-law pole: the σ-loop's and the estimator's bandwidth)
BANDWIDTH_PHIS = (0.0, 0.3, 0.5, 0.7, 0.85)
#: estimator leaks λ tried by :func:`bandwidth_candidates` for law (21)-(22)
BANDWIDTH_LEAKS = (1.0, 0.999, 0.99)
#: observer radii tried by :func:`bandwidth_candidates` for law (23)-(24)
BANDWIDTH_OBSERVER_RADII = (0.3, 0.6, 0.8, 0.9, 0.95)
#: modulus distance from 1 within which a closed-loop eigenvalue counts as on the unit circle; the z = 1
#: mode of the dynamic laws is exact to rounding (1e-15), a leak of 0.999 moves it by about 1e-6
UNIT_CIRCLE_TOL = 1e-9


# ------------------------------------------------------------------------------------------ noise gains


@dataclass(frozen=True)
class NoiseGains:
    """Closed-loop response to white sensor noise of a run of ``steps`` samples from rest (stage *verify*).

    Standard deviations at the last sample (the largest over the run where a mode does not decay),
    in output units (errors), drive units (drive) and drive units per second (drive velocity).

    Attributes
    ----------
    measured_error_std : (p,) noise part of ``y + n - r``, what the verifier's VAF sees
    output_std : (p,) noise part of the true output ``y`` (what the noise makes the rig do)
    drive_std : (m,) noise part of the total drive
    drive_velocity_std : (m,)
    stationary_drive_std : (m,) the limit N -> inf (``inf`` when a mode on the unit circle is excited)
    stationary_measured_error_std : (p,)
    wander_rate : (m,) drive variance added per sample by the modes on the unit circle (drive units²);
        the wander's std grows like ``sqrt(wander_rate * N)``
    unit_circle_modes : complex array, the closed-loop eigenvalues within :data:`UNIT_CIRCLE_TOL` of the circle
    spectral_radius : float; steps : int; noise_std : (p,)
    """

    measured_error_std: np.ndarray
    output_std: np.ndarray
    drive_std: np.ndarray
    drive_velocity_std: np.ndarray
    stationary_drive_std: np.ndarray
    stationary_measured_error_std: np.ndarray
    wander_rate: np.ndarray
    unit_circle_modes: np.ndarray
    spectral_radius: float
    steps: int
    noise_std: np.ndarray

    def __post_init__(self):
        for k in ("measured_error_std", "output_std", "drive_std", "drive_velocity_std", "stationary_drive_std",
                  "stationary_measured_error_std", "wander_rate", "noise_std"):
            object.__setattr__(self, k, readonly(getattr(self, k)))
        object.__setattr__(self, "unit_circle_modes", readonly(self.unit_circle_modes, complex))

    @property
    def drive_gain(self) -> np.ndarray:
        """(m,) drive std per unit of noise, ``drive_std / ‖noise_std‖`` (the noise-to-drive gain)."""
        return self.drive_std / max(float(np.linalg.norm(self.noise_std)), 1e-300)


def _noise_system(cl):
    """Closed loop driven by the noise (scaled later): states χ, input n, outputs [y; u; e_m] (n as -r)."""
    m = cl.m
    return cl.A, -cl.B[:, m:], cl.C, -cl.D[:, m:]


def noise_gains(A: np.ndarray, B: np.ndarray, C: np.ndarray, controller: Controller | None, *,
                noise_std: ArrayLike, steps: int) -> NoiseGains:
    """The closed loop's transfer from white sensor noise to the error, output and drive (module doc).

    Parameters
    ----------
    A (n, n), B (n, m), C (p, n) : the plant (sampled with the controller's Ts)
    controller : studio.smc.Controller, or None for the open loop
    noise_std : (p,) std per output, in output units
    steps : int, the run length N

    The loop is :func:`studio.loop.closed_loop`; variances from :func:`finite_gramian` on the noise input
    (for the drive velocity on the loop augmented with its previous state and noise, since
    ``Δu[k] = C_u (χ[k] - χ[k-1]) + D_u (n[k] - n[k-1])``). The wander of the unit-circle modes is
    ``|C_u v|² |wᴴ B_n|²`` per sample with right/left eigenvectors ``v, w`` (``wᴴ v = 1``).
    """
    cl = closed_loop(A, B, C, controller)
    n_, m, p = cl.n + cl.nc, cl.m, cl.p
    sn = np.broadcast_to(np.asarray(noise_std, dtype=float), (p,))
    if np.any(~(sn >= 0)):
        raise DesignError(f"noise_std must be non-negative, one per output; got {noise_std}")
    N = int(steps)
    if N < 1:
        raise DimensionError(f"steps must be >= 1, got {steps}")
    Acl, Bn, Cn, Dn = _noise_system(cl)
    Bn, Dn = Bn * sn[None, :], Dn * sn[None, :]
    lam, V = np.linalg.eig(Acl) if n_ else (np.zeros(0, complex), np.zeros((0, 0)))
    rho = float(np.max(np.abs(lam))) if lam.size else 0.0
    iy, iu, ie = slice(0, p), slice(p, p + m), slice(p + m, 2 * p + m)
    Cu, Du = Cn[iu], Dn[iu]
    # drive velocity: state [χ[k]; χ[k-1]; n[k-1]]
    Aa = np.zeros((2 * n_ + p, 2 * n_ + p))
    Aa[:n_, :n_] = Acl
    Aa[n_:2 * n_, :n_] = np.eye(n_)
    Ba = np.vstack([Bn, np.zeros((n_, p)), np.eye(p)])
    Ca = np.hstack([Cu, -Cu, -Du])
    Ts = float(controller.Ts) if controller is not None else 1.0
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable loop: its variances overflow to inf
        # y[N-1] = C x[N-1] + D n[N-1], x[N-1] holds N-1 noise samples
        var = np.diag(Cn @ finite_gramian(Acl, Bn @ Bn.T, N - 1) @ Cn.T + Dn @ Dn.T)
        var_du = np.diag(Ca @ finite_gramian(Aa, Ba @ Ba.T, N - 1) @ Ca.T + Du @ Du.T) / Ts**2
    var = np.where(np.isfinite(var), var, np.inf)
    var_du = np.where(np.isfinite(var_du), var_du, np.inf)
    on = np.abs(np.abs(lam) - 1.0) < UNIT_CIRCLE_TOL
    wander = np.zeros(m)
    if on.any():
        Wl = np.linalg.inv(V)  # rows: left eigenvectors with w_i^H v_i = 1
        for i in np.flatnonzero(on):
            wander += np.abs(Cu @ V[:, i]) ** 2 * float(np.sum(np.abs(Wl[i] @ Bn) ** 2))
    st = _stationary_variance(Acl, Bn, Cn, Dn, rho)
    return NoiseGains(measured_error_std=np.sqrt(var[ie]), output_std=np.sqrt(var[iy]), drive_std=np.sqrt(var[iu]),
                      drive_velocity_std=np.sqrt(var_du), stationary_drive_std=np.sqrt(st[iu]),
                      stationary_measured_error_std=np.sqrt(st[ie]), wander_rate=wander, unit_circle_modes=lam[on],
                      spectral_radius=rho, steps=N, noise_std=sn.copy())


def _stationary_variance(A, B, C, D, rho):
    """Stationary output variances of ``x+ = A x + B n``, ``y = C x + D n`` (white n, unit covariance).

    Modes on the unit circle are split off (ordered real Schur form, then the Sylvester equation that
    block-diagonalises it): an output that sees an excited one has variance inf, the others get the
    stable part's Lyapunov solution. An unstable loop gives inf everywhere.
    """
    n, q = A.shape[0], C.shape[0]
    if rho > 1.0 + UNIT_CIRCLE_TOL:
        return np.full(q, np.inf)
    if n == 0:
        return np.diag(D @ D.T).copy()
    T, U, k = sla.schur(A, output="real", sort=lambda re, im: np.hypot(re, im) < 1.0 - UNIT_CIRCLE_TOL)
    T11, T12, T22 = T[:k, :k], T[:k, k:], T[k:, k:]
    X = sla.solve_sylvester(T11, -T22, -T12) if k < n else np.zeros((k, 0))
    # z = M⁻¹ Uᵀ x with M = [[I, X], [0, I]]: z1 stable (T11), z2 on the circle (T22)
    Bz = U.T @ B
    B1, B2 = Bz[:k] - X @ Bz[k:], Bz[k:]
    C1, C2 = C @ U[:, :k], C @ (U[:, :k] @ X + U[:, k:])
    W1 = sla.solve_discrete_lyapunov(T11, B1 @ B1.T) if k else np.zeros((0, 0))
    var = np.diag(C1 @ W1 @ C1.T + D @ D.T).copy()
    if k < n:
        reach = np.linalg.norm(C2, axis=1) * np.linalg.norm(B2)
        scale = max(1.0, np.linalg.norm(C, 2) * np.linalg.norm(B, 2))
        var[reach > 1e-9 * scale] = np.inf
    return var


# ------------------------------------------------------------------------------------------ prediction


@dataclass(frozen=True)
class TrackingPrediction:
    """Linear prediction of the verifier's run of one controller at P plants (no limits, no nonlinear terms).

    The deterministic part is the noise-free run itself (the kernels' linear path on
    :func:`studio.loop.closed_loop`); the noise adds its expected variance (:func:`noise_gains`), so the
    predicted VAF of the measured outputs is ``1 - (var e + σ_e²) / (var y + σ_e²)`` (the noise is
    independent of the run). A loop that is unstable at a plant is predicted as the worst case there (VAF
    -inf, drives inf).

    Attributes (P plants, p outputs, m drives)
    ----------
    vaf : (P, p) percent, with noise; vaf_noise_free : (P, p) without (the ideal-system figure)
    error_rms, band_error_rms : (P, p) of the noise-free error, all frequencies / inside ``band``
        (what the loop leaves of the feed-forward error: the rejection side)
    noise_error_std, band_noise_error_std : (P, p) of the noise part of the measured error (the noise floor)
    drive_peak, drive_velocity_peak : (P, m) of the noise-free drive (velocity per s)
    drive_noise_std, drive_velocity_noise_std : (P, m) of the drive's noise part at the end of the run
    spectral_radius : (P,); band : (lo, hi) Hz; steps : N
    """

    vaf: np.ndarray
    vaf_noise_free: np.ndarray
    error_rms: np.ndarray
    band_error_rms: np.ndarray
    noise_error_std: np.ndarray
    band_noise_error_std: np.ndarray
    drive_peak: np.ndarray
    drive_velocity_peak: np.ndarray
    drive_noise_std: np.ndarray
    drive_velocity_noise_std: np.ndarray
    spectral_radius: np.ndarray
    band: tuple
    steps: int

    def __post_init__(self):
        for name in ("vaf", "vaf_noise_free", "error_rms", "band_error_rms", "noise_error_std",
                     "band_noise_error_std", "drive_peak", "drive_velocity_peak", "drive_noise_std",
                     "drive_velocity_noise_std", "spectral_radius"):
            object.__setattr__(self, name, readonly(getattr(self, name)))

    @property
    def worst_vaf(self) -> np.ndarray:
        """(p,) lowest predicted VAF over the plants, per output."""
        return np.min(self.vaf, axis=0)


def _plant_arrays(plants):
    out = []
    for i, pl in enumerate(plants):
        if isinstance(pl, tuple | list) and len(pl) == 3:
            A, B, C = pl
        elif all(hasattr(pl, k) for k in ("A", "B", "C")):
            A, B, C = pl.A, pl.B, pl.C
        else:
            raise DimensionError(f"plants[{i}] must be an (A, B, C) triple or have .A, .B, .C; got {type(pl).__name__}")
        out.append(tuple(np.asarray(M, dtype=float) for M in (A, B, C)))
    if not out:
        raise DimensionError("at least one plant (A, B, C) is needed")
    return out


def _band_noise_std(cl, sn, band, Ts, n_freq=1024):
    """Std of the measured error's noise part inside ``band``: ``(1/π) ∫_band |H(e^{jθ})|² dθ``, trapezoids on
    ``n_freq`` frequencies (at 50 Hz of band, 0.05 Hz apart: finer than the resonances of a damped suspension)."""
    Acl, Bn, Cn, Dn = _noise_system(cl)
    p, m = cl.p, cl.m
    ie = slice(p + m, 2 * p + m)
    f = np.linspace(band[0], band[1], n_freq)
    H = frf_of_model(Acl, Bn * sn[None, :], Cn[ie], Dn[ie] * sn[None, :], ts=Ts, freqs=f)
    dens = np.sum(np.abs(H) ** 2, axis=2)  # (F, p)
    return np.sqrt(2.0 * Ts * np.trapezoid(dens, f, axis=0))


def predict_tracking(controller: Controller | None, plants: Sequence, u_ff: ArrayLike, r: ArrayLike, *,
                     noise_std: ArrayLike | None = None, band: tuple[float, float] | None = None) -> TrackingPrediction:
    """Predict the rig run of ``controller`` on each plant: tracking, noise floor and drive (module doc).

    Parameters
    ----------
    controller : studio.smc.Controller
    plants : sequence of (A, B, C) triples (or objects with ``.A, .B, .C``, e.g. DiscretePlant), sampled
        with the controller's Ts: the design points (model, system, vertices of the box)
    u_ff : (N, m) feed-forward drive; r : (N, p) target
    noise_std : (p,) sensor noise std per output (output units), None for none
    band : (lo, hi) Hz, default :func:`studio.comfort.default_band`

    Returns
    -------
    TrackingPrediction
    """
    Ts = float(controller.Ts)
    u_ff = np.asarray(u_ff, dtype=float)
    r = np.asarray(r, dtype=float)
    m, p = controller.Dk.shape
    if u_ff.ndim != 2 or u_ff.shape[1] != m or r.ndim != 2 or r.shape != (u_ff.shape[0], p):
        raise DimensionError(f"u_ff has shape {u_ff.shape} and r {r.shape}; expected (N, {m}) and (N, {p}) "
                             f"for a controller from {p} errors to {m} drives")
    N = u_ff.shape[0]
    sn = np.zeros(p) if noise_std is None else np.broadcast_to(np.asarray(noise_std, dtype=float), (p,))
    band = default_band(Ts) if band is None else (float(band[0]), float(band[1]))
    arrays = _plant_arrays(plants)
    loops = [closed_loop(A, B, C, controller) for A, B, C in arrays]
    rho = np.array([cl.spectral_radius() for cl in loops])
    sim = simulate_loops(stack_loops(loops), u_ff, r, ts=Ts)
    e = sim.y - r[None]
    u = sim.u
    f = np.fft.rfftfreq(N, Ts)
    inband = (f >= band[0]) & (f <= band[1])
    P = len(arrays)
    vaf, vaf0 = np.full((P, p), -np.inf), np.full((P, p), -np.inf)
    nstd, nbstd = np.full((P, p), np.inf), np.full((P, p), np.inf)
    ustd, dustd = np.full((P, m), np.inf), np.full((P, m), np.inf)
    err, berr = np.full((P, p), np.inf), np.full((P, p), np.inf)
    upk, dupk = np.full((P, m), np.inf), np.full((P, m), np.inf)
    for i, ((A, B, C), cl) in enumerate(zip(arrays, loops)):
        if rho[i] > 1.0 + UNIT_CIRCLE_TOL or not (np.isfinite(e[i]).all() and np.isfinite(u[i]).all()):
            continue
        eb = np.fft.irfft(np.where(inband[:, None], np.fft.rfft(e[i], axis=0), 0.0), N, axis=0)
        g = noise_gains(A, B, C, controller, noise_std=sn, steps=N)
        var_n = g.measured_error_std**2
        ve, vy = e[i].var(axis=0), (r + e[i]).var(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            vaf[i] = 100.0 * (1.0 - (ve + var_n) / (vy + var_n))
            vaf0[i] = 100.0 * (1.0 - ve / vy)
        nstd[i], nbstd[i] = g.measured_error_std, _band_noise_std(cl, sn, band, Ts)
        ustd[i], dustd[i] = g.drive_std, g.drive_velocity_std
        err[i], berr[i] = np.sqrt(np.mean(e[i] ** 2, axis=0)), np.sqrt(np.mean(eb**2, axis=0))
        upk[i] = np.max(np.abs(u[i]), axis=0)
        dupk[i] = np.max(np.abs(np.diff(np.vstack([np.zeros((1, m)), u[i]]), axis=0)), axis=0) / Ts
    return TrackingPrediction(vaf=vaf, vaf_noise_free=vaf0, error_rms=err, band_error_rms=berr, noise_error_std=nstd,
                              band_noise_error_std=nbstd, drive_peak=upk, drive_velocity_peak=dupk,
                              drive_noise_std=ustd, drive_velocity_noise_std=dustd, spectral_radius=rho, band=band,
                              steps=N)


# ------------------------------------------------------------------------------------------ bandwidth design


@dataclass(frozen=True)
class BandwidthDesign:
    """Stage *design*: the bandwidth (Φ, leak λ, observer radius) chosen from the noise and the target.

    Attributes
    ----------
    controller : the chosen candidate; index : its position in ``candidates``
    candidates : tuple of Controller; labels : tuple of dicts (what each candidate varies)
    predictions : tuple of :class:`TrackingPrediction`, one per candidate
    worst_vaf : (C, p) predicted worst VAF over the plants, per candidate and output
    within_limits : (C,) bool: stable at every plant, and the predicted drive (noise-free peak +
        ``peak_factor`` noise stds) inside the stroke and velocity limits everywhere
    excess : (C,) largest ratio of predicted drive to limit (<= 1 inside; inf where unstable)
    rule : str, the trade-off as applied
    ranking : tuple of candidate indices in the rule's order (the chosen first)
    """

    controller: object
    index: int
    candidates: tuple
    labels: tuple
    predictions: tuple
    worst_vaf: np.ndarray
    within_limits: np.ndarray
    excess: np.ndarray
    rule: str
    ranking: tuple = ()

    def shortlist(self, n: int = 3) -> tuple:
        """Indices of the ``n`` best by the rule and the ``n`` best predicted worst VAF ignoring the limits.

        For the verifier to decide (:func:`studio.verify.pick_design`): the linear prediction does not know
        what a limit does to a law once it acts, and a law with anti-windup may track well with the
        velocity limit active now and then.
        """
        score = np.where(np.isfinite(self.worst_vaf), self.worst_vaf, -np.inf).min(axis=1)
        by_vaf = [int(i) for i in np.argsort(-score, kind="stable") if np.isfinite(self.excess[i])][:n]
        out = []
        for i in list(self.ranking[:n]) + by_vaf:
            if i not in out:
                out.append(int(i))
        return tuple(out)

    def table(self) -> list:
        """One row per candidate: its label, predicted worst VAF, in-band error, noise floor and drive noise."""
        rows = []
        for i, (lab, pr) in enumerate(zip(self.labels, self.predictions)):
            rows.append(dict(lab) | {
                "chosen": i == self.index,
                "worst_vaf": self.worst_vaf[i].tolist(),
                "band_error_rms": np.max(pr.band_error_rms, axis=0).tolist(),
                "band_noise_error_std": np.max(pr.band_noise_error_std, axis=0).tolist(),
                "noise_error_std": np.max(pr.noise_error_std, axis=0).tolist(),
                "drive_noise_std": np.max(pr.drive_noise_std, axis=0).tolist(),
                "drive_velocity_noise_std": np.max(pr.drive_velocity_noise_std, axis=0).tolist(),
                "spectral_radius": float(np.max(pr.spectral_radius)),
                "within_limits": bool(self.within_limits[i]),
                "excess": float(self.excess[i]),
            })
        return rows


def bandwidth_candidates(kind: str, cf: CanonicalForm, surface: Surface, *, Ts: float,
                         phis: Sequence[float] = BANDWIDTH_PHIS, leaks: Sequence[float] = BANDWIDTH_LEAKS,
                         observer_radii: Sequence[float] = BANDWIDTH_OBSERVER_RADII, L: ArrayLike | None = None,
                         anti_windup: bool = True) -> tuple:
    """Controllers of one kind over the bandwidth settings, for :func:`design_bandwidth`.

    ``"smc"``: Φ; ``"smc_de"``: Φ x leak λ; ``"smc_seo"``: Φ x observer radius (or Φ alone with a given
    gain ``L``, e.g. an LMI one). Φ = φ I for every input. ``surface`` is one
    :class:`studio.smc.Surface` or a sequence of them (e.g. :func:`studio.smc.design_surface` at several
    radii: the sliding motion's speed is a bandwidth too); labels then carry ``surface`` (the index) and
    ``surface_radius`` (largest movable sliding eigenvalue). With ``anti_windup`` (default: the candidates
    are for a rig with limits) every law is fed the applied drive. Returns ``(controllers, labels)``; a
    setting whose law cannot be built (e.g. an observer placement that fails) is skipped.
    """
    if kind not in CONTROLLER_KINDS:
        raise DesignError(f"unknown controller kind {kind!r}; choose from {list(CONTROLLER_KINDS)}")
    several = isinstance(surface, Sequence)
    surfaces = tuple(surface) if several else (surface,)
    ctrls, labels = [], []
    for j, surf in enumerate(surfaces):
        tag = {}
        if several:
            mov = np.abs(np.asarray(surf.movable))
            tag = {"surface": j, "surface_radius": float(mov.max()) if mov.size else 0.0}
        for phi in phis:
            Phi = float(phi) * np.eye(cf.m)
            if kind == "smc":
                opts = [({}, {})]
            elif kind == "smc_de":
                opts = [({"leak": float(lam)}, {"leak": float(lam)}) for lam in leaks]
            elif L is not None:
                opts = [({"L": np.asarray(L, dtype=float)}, {"observer": "given L"})]
            else:
                opts = [({"radius": float(o)}, {"observer_radius": float(o)}) for o in observer_radii]
            for kw, lab in opts:
                try:
                    K = build_controller(kind, cf, surf, Phi, Ts=Ts, anti_windup=anti_windup, **kw)
                except (DesignError, StructureError):
                    continue
                ctrls.append(K)
                labels.append({"kind": kind} | tag | {"Phi": float(phi)} | lab)
    return tuple(ctrls), tuple(labels)


def design_bandwidth(candidates: Sequence, plants: Sequence, u_ff: ArrayLike, r: ArrayLike, *, noise_std: ArrayLike,
                     band: tuple[float, float] | None = None, u_min: ArrayLike | None = None,
                     u_max: ArrayLike | None = None, rate_max: ArrayLike | None = None, peak_factor: float = 4.0,
                     tolerance: float = 0.002, labels: Sequence[str] | None = None) -> BandwidthDesign:
    """Choose the bandwidth of a law from the sensor noise and the target: noise gain against rejection.

    Every candidate (e.g. :func:`bandwidth_candidates`: the reaching-law pole Φ, the estimator leak λ,
    the observer radius) is predicted on every plant by :func:`predict_tracking`. Trade-off (module doc):
    a faster law rejects more of the feed-forward error in the band and amplifies more sensor noise into
    the outputs and the drive velocity. The rule:

    1. stable at every plant, and the predicted drive within the limits everywhere: the noise-free peak
       plus ``peak_factor`` noise stds inside ``[u_min, u_max]`` and below ``rate_max`` (a drive that
       reaches a limit leaves the linear prediction: the rig clips it); if no candidate qualifies, the
       smallest excess is taken;
    2. among those, the largest predicted worst VAF (noise included) over the plants and outputs;
    3. within ``tolerance`` percentage points of it, the smallest drive-velocity noise std (the quietest
       drive of the equally good).

    Parameters
    ----------
    candidates : sequence of Controller; labels : sequence of dicts (default ``{"candidate": i}``)
    plants, u_ff, r, noise_std, band : as :func:`predict_tracking`
    u_min, u_max, rate_max : (m,) limits in drive units (per s for ``rate_max``), None for none
    peak_factor : noise stds added to the noise-free peaks (4: a Gaussian exceeds it at 6e-5 of samples)
    """
    candidates = tuple(candidates)
    if not candidates:
        raise DesignError("design_bandwidth needs at least one candidate controller")
    labels = tuple(labels) if labels is not None else tuple({"candidate": i} for i in range(len(candidates)))
    if len(labels) != len(candidates):
        raise DimensionError(f"{len(labels)} labels for {len(candidates)} candidates; give one per candidate")
    plants = _plant_arrays(plants)
    preds = tuple(predict_tracking(K, plants, u_ff, r, noise_std=noise_std, band=band) for K in candidates)
    m = candidates[0].Dk.shape[0]

    def lim(v, sign):
        return np.full(m, np.inf) if v is None else sign * np.broadcast_to(np.asarray(v, dtype=float), (m,))

    stroke = np.minimum(lim(u_min, -1.0), lim(u_max, 1.0))
    rate = lim(rate_max, 1.0)
    with np.errstate(invalid="ignore"):
        excess = np.array([max(float(np.max((pr.drive_peak + peak_factor * pr.drive_noise_std) / stroke)),
                               float(np.max((pr.drive_velocity_peak + peak_factor * pr.drive_velocity_noise_std)
                                            / rate)))
                           for pr in preds])
    excess = np.where(np.isfinite(excess), excess, np.inf)
    worst = np.array([pr.worst_vaf for pr in preds])
    score = np.where(np.isfinite(worst), worst, -np.inf).min(axis=1)
    inside = excess <= 1.0
    pool = np.flatnonzero(inside) if inside.any() else np.array([int(np.argmin(excess))])
    best = float(np.max(score[pool]))
    near = [int(i) for i in pool if score[i] >= best - tolerance]
    quiet = [float(np.max(preds[i].drive_velocity_noise_std)) for i in near]
    idx = near[int(np.argmin(quiet))]
    sn = np.atleast_1d(np.asarray(noise_std, dtype=float))
    rule = (f"{len(candidates)} candidates predicted on {len(plants)} plants, noise std "
            f"{np.array2string(sn, precision=3)}: {int(inside.sum())} stable with the drive (peak + "
            f"{peak_factor:g} noise std) within the limits"
            + ("" if inside.any() else " (none: the smallest excess is taken)")
            + f"; best predicted worst VAF {best:.3f} %; of the {len(near)} within {tolerance:g} points the "
              f"quietest drive ({min(quiet):.3g} per s velocity noise std): {labels[idx]}")
    quiet_all = np.array([float(np.max(pr.drive_velocity_noise_std)) for pr in preds])

    def order(i):  # the same rule for the others: inside the limits first (else by excess), then the VAF
        lead = (not inside[i],) if inside.any() else (excess[i],)
        return lead + (-score[i] if np.isfinite(score[i]) else np.inf, quiet_all[i])

    rest = sorted((i for i in range(len(candidates)) if i != idx), key=order)
    return BandwidthDesign(controller=candidates[idx], index=idx, candidates=candidates, labels=labels,
                           predictions=preds, worst_vaf=readonly(worst), within_limits=readonly(inside),
                           excess=readonly(excess), rule=rule, ranking=(idx, *rest))


def design_estimator_bandwidth(cf: CanonicalForm, surface: Surface, plants: Sequence, u_ff: ArrayLike, r: ArrayLike,
                               *, Ts: float, noise_std: ArrayLike, band: tuple[float, float] | None = None,
                               phis: Sequence[float] = BANDWIDTH_PHIS, leaks: Sequence[float] = BANDWIDTH_LEAKS,
                               u_min: ArrayLike | None = None, u_max: ArrayLike | None = None,
                               rate_max: ArrayLike | None = None, anti_windup: bool = True,
                               peak_factor: float = 4.0, tolerance: float = 0.002) -> BandwidthDesign:
    """Φ and the leak λ of the disturbance estimator (21)-(22) from the noise level and the target.

    :func:`bandwidth_candidates` over Φ x λ, chosen by :func:`design_bandwidth` (its rule is the stated
    trade-off). The estimator passes σ through ``(1 - Φz⁻¹)/(1 - λz⁻¹)``: Φ sets how fast σ is driven back
    (rejection in the band) and how much of the noise reaches the drive; λ < 1 bounds the drive's noise
    wander along the direction a z = 1 invariant zero hides (:func:`studio.smc.estimator_controller`).
    """
    ctrls, labels = bandwidth_candidates("smc_de", cf, surface, Ts=Ts, phis=phis, leaks=leaks,
                                         anti_windup=anti_windup)
    return design_bandwidth(ctrls, plants, u_ff, r, noise_std=noise_std, band=band, u_min=u_min, u_max=u_max,
                            rate_max=rate_max, peak_factor=peak_factor, tolerance=tolerance, labels=labels)
