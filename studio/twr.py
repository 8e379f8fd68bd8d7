"""The industrial baseline: time waveform replication by drive-file iteration (docs/methods.md §6).

What a rig engineer does today with an iterative tool (MTS RPC-style), here on the simulated system:

1. **Identify** the rig FRF from a broadband random-noise run: H1 estimator with Welch averaging and
   coherence, :func:`studio.frf.estimate_frf` (:func:`identify_rig`).
2. **Regularised inverse** ``H+ = (H^H W H + beta I)^-1 H^H W`` (least squares over the outputs for
   p > m, outputs weighted by ``W = diag(1 / var(r_j))`` so that each channel counts by its own size),
   zeroed where the coherence is low and outside the iteration band, with a raised-cosine taper at the
   band edges (:func:`regularised_inverse`).
3. **Initial drive** ``u_0 = H+ r``; 4. **iterate**, one rig run each, ``u_{i+1} = u_i + alpha H+ (r - y_i)``.

``H+`` is applied to whole records (:func:`apply_inverse`): its impulse response (the inverse FFT of
``H+`` on the FRF's frequency grid, centred, because an inverse is non-causal, and tapered) is
convolved with the zero-padded error record, so there is no circular wrap-around.

The defaults are the choices a rig engineer would make for a road replication: iteration gain
``alpha = 0.7`` (0.3-0.9 is the usual range; below 1 for robustness to FRF error), regularisation
``beta = 1e-3`` of the largest weighted gain in the band, coherence gate 0.9, and an iteration band
that holds 99.95 % of each target channel's power, at most 0.8 x Nyquist.

Counting rig runs: one identification (noise) run, then one run per drive played: playing ``u_0`` is
iteration 0, so reaching iteration ``i`` costs ``1 + (i + 1)`` runs. A sliding-mode controller needs
one run (its design uses the model, not the rig).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike

from .errors import DimensionError, ProblemError
from .frf import FRF, estimate_frf, frf_of_model
from .lti import lsim
from .metrics import vaf
from .problem import BaselineSpec
from .rig import Rig

if TYPE_CHECKING:
    from .discretize import DiscretePlant
    from .plant import SymbolicPlant

__all__ = [
    "InverseFRF",
    "TWRResult",
    "plant_runner",
    "identify_rig",
    "exact_frf",
    "iteration_band",
    "regularised_inverse",
    "apply_inverse",
    "drive_iteration",
    "twr_baseline",
    "runs_to_match",
]


@dataclass(frozen=True)
class InverseFRF:
    """Regularised, band-limited, coherence-gated inverse ``H+`` on a frequency grid.

    freqs : (F,) Hz; Hinv : (F, m, p) complex; band : (lo, hi) Hz; beta : absolute regularisation;
    weights : (p,) output weights; gate : (F,) taper x coherence gate actually applied (0..1); ts : s
    """

    freqs: np.ndarray
    Hinv: np.ndarray
    band: tuple
    beta: float
    weights: np.ndarray
    gate: np.ndarray
    ts: float


@dataclass(frozen=True)
class TWRResult:
    """History of a drive-file iteration on one target.

    vaf : (I+1, p) VAF per output after each played drive (row 0: the initial drive ``u_0``)
    rms_error : (I+1, p); u : (N, m) last drive; y : (N, p) last response
    settings : BaselineSpec; band : (lo, hi) Hz used; frf : the FRF used; frf_source : "identified" or
    "exact"; ident_runs : rig runs spent on identification (0 for an exact FRF)
    """

    vaf: np.ndarray
    rms_error: np.ndarray
    u: np.ndarray
    y: np.ndarray
    settings: BaselineSpec
    band: tuple
    frf: FRF
    frf_source: str
    ident_runs: int
    drives: tuple = field(default=(), repr=False)

    def rig_runs(self, iteration: int) -> int:
        """Rig runs spent to reach ``iteration`` (0 = the initial drive)."""
        return self.ident_runs + iteration + 1

    def iterations_to_match(self, vaf_target: float | ArrayLike) -> int | None:
        """First iteration whose VAF reaches ``vaf_target`` on every output (None: not reached)."""
        return runs_to_match(self.vaf, vaf_target)

    def as_dict(self) -> dict:
        return {
            "vaf": self.vaf.tolist(), "rms_error": self.rms_error.tolist(), "band": list(self.band),
            "alpha": self.settings.alpha, "beta": self.settings.beta,
            "coherence_min": self.settings.coherence_min, "iterations": int(self.vaf.shape[0] - 1),
            "nperseg": self.settings.nperseg, "frf_source": self.frf_source, "ident_runs": self.ident_runs,
            "ident_seconds": self.settings.ident_seconds if self.ident_runs else 0.0,
        }


def runs_to_match(vaf_history: ArrayLike, vaf_target: float | ArrayLike) -> int | None:
    """First row of ``vaf_history`` (I+1, p) that is >= ``vaf_target`` (p,) on every output."""
    hist = np.asarray(vaf_history, dtype=float)
    tgt = np.asarray(vaf_target, dtype=float)
    ok = np.all(hist >= tgt[None, :], axis=1)
    idx = np.flatnonzero(ok)
    return int(idx[0]) if idx.size else None


def plant_runner(plant: DiscretePlant, *, noise_std: ArrayLike | None = None,
                 seed: int = 0) -> Callable[[np.ndarray], np.ndarray]:
    """A rig run on a :class:`~studio.discretize.DiscretePlant` from rest: ``u (N, m) -> y (N, p)``.

    With ``noise_std`` (p,), each run adds fresh white measurement noise (seeded by run number).
    """
    count = [0]

    def run(u):
        y, _ = lsim(plant.A, plant.B, plant.C, plant.D, u)
        if noise_std is not None:
            rng = np.random.default_rng([int(seed), count[0]])
            y = y + rng.standard_normal(y.shape) * np.asarray(noise_std, dtype=float)
        count[0] += 1
        return y

    return run


def iteration_band(r: ArrayLike, ts: float, *, power: float = 0.9995,
                   nperseg: int | None = None) -> tuple[float, float]:
    """The band holding ``power`` of every target channel's power (equal tails per channel, the union
    over channels), cut at 0.8 x Nyquist: what a rig engineer reads off the target's PSD."""
    r = np.asarray(r, dtype=float)
    nper = int(min(nperseg or 4096, r.shape[0]))
    f, P = scipy.signal.welch(r, fs=1.0 / ts, nperseg=nper, axis=0)
    c = np.cumsum(P, axis=0)
    c = c / np.where(c[-1] > 0, c[-1], 1.0)
    tail = (1.0 - power) / 2.0
    lo = min(f[max(int(np.searchsorted(c[:, j], tail)) - 1, 1)] for j in range(r.shape[1]))
    hi = max(f[min(int(np.searchsorted(c[:, j], 1.0 - tail)) + 1, f.size - 1)] for j in range(r.shape[1]))
    return float(lo), float(min(hi, 0.8 * 0.5 / ts))


def identify_rig(run: Callable[[np.ndarray], np.ndarray], *, ts: float, m: int, band: tuple[float, float],
                 seconds: float = 240.0, rms: float = 1.0, seed: int = 0, nperseg: int = 4096,
                 peak_max: ArrayLike | None = None, rate_max: ArrayLike | None = None) -> FRF:
    """FRF from one random-noise rig run: Gaussian noise band-limited to ``band`` (FFT mask), RMS
    ``rms`` per input, uncorrelated between inputs; H1 with Welch averaging (:func:`estimate_frf`).

    With actuator limits (``peak_max`` stroke, ``rate_max`` velocity, per input) the noise is scaled
    down so that it stays within 80 % of them, as a rig engineer keeps the identification run linear."""
    N = int(round(seconds / ts))
    if N < 2 * nperseg:
        raise ProblemError(
            f"the identification run has {N} samples, fewer than two FRF segments of {nperseg}; "
            f"run longer (ident_seconds) or use a smaller nperseg"
        )
    rng = np.random.default_rng(seed)
    X = np.fft.rfft(rng.standard_normal((N, m)), axis=0)
    f = np.fft.rfftfreq(N, ts)
    lo, hi = band
    X[(f < 0.5 * lo) | (f > min(1.25 * hi, 0.5 / ts))] = 0.0
    u = np.fft.irfft(X, n=N, axis=0)
    u *= rms / np.sqrt(np.mean(u**2, axis=0))
    scale = np.ones(m)
    if peak_max is not None:
        scale = np.minimum(scale, 0.8 * np.asarray(peak_max, dtype=float) / np.max(np.abs(u), axis=0))
    if rate_max is not None:
        vel = np.max(np.abs(np.diff(u, axis=0)), axis=0) / ts
        scale = np.minimum(scale, 0.8 * np.asarray(rate_max, dtype=float) / vel)
    u = u * scale
    y = run(u)
    return estimate_frf(u, y, ts=ts, nperseg=nperseg)


def exact_frf(plant: DiscretePlant, *, nperseg: int = 4096) -> FRF:
    """The exact FRF of a plant on the grid of ``nperseg`` (coherence 1): the ideal identification."""
    freqs = np.fft.rfftfreq(nperseg, plant.Ts)
    H = frf_of_model(plant.A, plant.B, plant.C, plant.D, ts=plant.Ts, freqs=freqs)
    return FRF(freqs=freqs, H=H, coherence=np.ones((freqs.size, H.shape[1])), ts=plant.Ts)


def regularised_inverse(frf: FRF, *, band: tuple[float, float], beta: float = 1e-3, coherence_min: float = 0.9,
                        weights: ArrayLike | None = None) -> InverseFRF:
    """``H+ = (H^H W H + beta_abs I)^-1 H^H W`` per frequency (docs/methods.md §6 step 2).

    ``beta_abs = beta * max_band ||W^(1/2) H||^2``. At each frequency an output whose coherence is
    below ``coherence_min`` gets weight 0 (its measurement says nothing reliable there); where no
    output is coherent ``H+ = 0``. ``H+`` is multiplied by a gate that is 1 inside ``band``, 0
    outside, with a raised-cosine taper over the outer 10 % (in log frequency) of the band.
    """
    f = np.asarray(frf.freqs)
    H = np.asarray(frf.H)
    F, p, m = H.shape
    w = np.ones(p) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (p,) or np.any(~(w > 0)):
        raise DimensionError(f"weights must be {p} positive numbers (one per output), got {w}")
    lo, hi = (float(b) for b in band)
    inband = (f >= lo) & (f <= hi) & (f > 0)
    if inband.sum() < 2:
        raise ProblemError(
            f"the band [{lo}, {hi}] Hz holds {inband.sum()} FRF bins (resolution {f[1] - f[0]:.3g} Hz); "
            f"widen the band or use a longer nperseg"
        )
    # an output whose coherence is low at a frequency drops out of the least squares there
    coh_ok = np.asarray(frf.coherence) >= coherence_min  # (F, p)
    wf = w[None, :] * coh_ok
    Wh = np.sqrt(wf)[:, :, None]
    HW = H * Wh  # W^(1/2) H per frequency
    g2 = np.linalg.norm(HW[inband], ord=2, axis=(1, 2)) ** 2
    beta_abs = float(beta) * float(np.max(g2))
    if beta_abs == 0.0:
        beta_abs = np.finfo(float).tiny
    HWh = np.conj(np.transpose(HW, (0, 2, 1)))  # (F, m, p)
    G = HWh @ HW + beta_abs * np.eye(m)[None]
    Hinv = np.linalg.solve(G, HWh) * np.sqrt(wf)[:, None, :]  # (H^H W H + b)^-1 H^H W
    # gate: band with log-frequency raised-cosine edges, times the coherence test
    gate = np.zeros(F)
    lf = np.log(np.where(f > 0, f, 1.0))
    llo, lhi = math.log(lo if lo > 0 else f[1]), math.log(hi)
    edge = 0.1 * (lhi - llo)
    x = np.clip(np.minimum(lf - llo, lhi - lf) / edge, 0.0, 1.0)
    gate[inband] = 0.5 - 0.5 * np.cos(np.pi * x[inband])
    gate[inband & (x >= 1.0)] = 1.0
    gate = gate * np.any(coh_ok, axis=1)
    Hinv = Hinv * gate[:, None, None]
    return InverseFRF(freqs=f, Hinv=Hinv, band=(lo, hi), beta=beta_abs, weights=w, gate=gate, ts=frf.ts)


def _impulse_response(inv: InverseFRF):
    """Centred, tapered impulse response of ``H+`` (nperseg, m, p) and its centre index."""
    F = inv.freqs.size
    nper = 2 * (F - 1)
    h = np.fft.irfft(inv.Hinv, n=nper, axis=0)  # circular, index 0 = lag 0
    h = np.roll(h, nper // 2, axis=0)  # lags -nper/2 .. nper/2-1
    win = scipy.signal.windows.tukey(nper, alpha=0.25)
    return h * win[:, None, None], nper // 2


def apply_inverse(inv: InverseFRF, e: ArrayLike) -> np.ndarray:
    """``H+`` applied to a whole record ``e`` (N, p) -> (N, m): linear convolution with the centred
    inverse impulse response (zero padding, no circular wrap-around)."""
    e = np.asarray(e, dtype=float)
    h, c = _impulse_response(inv)
    m, p = h.shape[1], h.shape[2]
    if e.ndim != 2 or e.shape[1] != p:
        raise DimensionError(f"the error record has shape {e.shape}, expected (N, {p})")
    N = e.shape[0]
    out = np.zeros((N, m))
    for i in range(m):
        for j in range(p):
            full = scipy.signal.fftconvolve(e[:, j], h[:, i, j], mode="full")
            out[:, i] += full[c : c + N]
    return out


def drive_iteration(run: Callable[[np.ndarray], np.ndarray], r: ArrayLike, inv: InverseFRF, *, alpha: float,
                    iterations: int, keep_drives: bool = False,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """``u_0 = H+ r``; ``u_{i+1} = u_i + alpha H+ (r - y_i)``; VAF and RMS error after every run.

    Returns ``(vaf (I+1, p), rms_error (I+1, p), u, y, drives)``.
    """
    r = np.asarray(r, dtype=float)
    u = apply_inverse(inv, r)
    vafs, rmss, drives = [], [], []
    y = run(u)
    for i in range(int(iterations) + 1):
        vafs.append(vaf(y, r))
        rmss.append(np.sqrt(np.mean((y - r) ** 2, axis=0)))
        if keep_drives:
            drives.append(u.copy())
        if i == int(iterations):
            break
        u = u + alpha * apply_inverse(inv, r - y)
        y = run(u)
    return np.array(vafs), np.array(rmss), u, y, tuple(drives)


def twr_baseline(system: DiscretePlant, r: ArrayLike, *, settings: BaselineSpec | None = None, frf: FRF | None = None,
                 run: Callable[[np.ndarray], np.ndarray] | None = None, keep_drives: bool = False,
                 peak_max: ArrayLike | None = None, rate_max: ArrayLike | None = None) -> TWRResult:
    """The drive-file iteration on ``system`` (a DiscretePlant) for the target ``r`` (N, p).

    ``frf=None`` identifies the FRF from a noise run on the system (the industrial procedure, one rig
    run); pass :func:`exact_frf` of a plant for the ideal case. ``run`` replaces the rig
    (default :func:`plant_runner` of ``system``); ``peak_max`` / ``rate_max`` (per input) keep the
    identification noise within the actuator's stroke and velocity.
    """
    settings = settings or BaselineSpec()
    r = np.asarray(r, dtype=float)
    if r.ndim != 2 or r.shape[1] != system.p:
        raise DimensionError(f"r has shape {r.shape}, expected (N, {system.p})")
    ts = system.Ts
    run = run or plant_runner(system)
    weights = 1.0 / np.maximum(np.var(r, axis=0), np.finfo(float).tiny)
    band = settings.band or iteration_band(r, ts, power=settings.band_power)
    if frf is None:
        frf_used = identify_rig(run, ts=ts, m=system.m, band=band, seconds=settings.ident_seconds,
                                rms=settings.ident_rms or 1.0, seed=settings.ident_seed,
                                nperseg=settings.nperseg, peak_max=peak_max, rate_max=rate_max)
        source, ident_runs = "identified", 1
    else:
        frf_used, source, ident_runs = frf, "exact", 0
    inv = regularised_inverse(frf_used, band=band, beta=settings.beta, coherence_min=settings.coherence_min,
                              weights=weights)
    vaf, rms, u, y, drives = drive_iteration(run, r, inv, alpha=settings.alpha,
                                             iterations=settings.iterations, keep_drives=keep_drives)
    return TWRResult(vaf=vaf, rms_error=rms, u=u, y=y, settings=settings, band=band, frf=frf_used,
                     frf_source=source, ident_runs=ident_runs, drives=drives)


def compare_runs(result: TWRResult, controller_vaf: Mapping[str, object]) -> dict:
    """For each controller's single-run VAF (per output): the baseline iteration that first reaches
    it on every output and the rig runs that costs (None where it is not reached)."""
    out = {}
    for kind, v in controller_vaf.items():
        it = result.iterations_to_match(v)
        v = np.asarray(v, dtype=float)
        per_output = [runs_to_match(result.vaf[:, [j]], v[[j]]) for j in range(v.size)]
        out[kind] = {
            "controller_vaf": [float(x) for x in v],
            "iterations": it,
            "iterations_per_output": per_output,
            "rig_runs": None if it is None else result.rig_runs(it),
            "best_baseline_vaf": [float(x) for x in result.vaf.max(axis=0)],
        }
    return out


__all__.append("compare_runs")


def rig_runner(symbolic_plant: SymbolicPlant, params: Mapping[str, float], *, ts: float,
               rig: Rig | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """A rig run on the plant at ``params`` with the effects of a :class:`studio.rig.Rig` (actuator
    limits, sensor noise, nonlinear terms; default none), open loop: ``u (N, m) -> measured y (N, p)``.

    Each run draws fresh noise: run ``i`` uses the seed ``rig.noise.seed * 1000 + i``."""
    from .verify import loops_at_points

    rig = rig if rig is not None else Rig()
    stack = loops_at_points(symbolic_plant, [dict(params)], None, ts=ts, with_gamma=rig.nonlinear is not None)
    count = [0]

    def run(u):
        u = np.asarray(u, dtype=float)
        run_rig = rig
        if rig.noise is not None:
            seed = int(rig.noise.seed) * 1000 + count[0]
            run_rig = dataclasses.replace(rig, noise=dataclasses.replace(rig.noise, seed=seed))
        count[0] += 1
        sim = run_rig.simulate(stack, u, np.zeros((u.shape[0], stack.p)), ts=ts, points=[dict(params)])
        return (sim.y_measured if sim.y_measured is not None else sim.y)[0]

    return run


__all__ += ["rig_runner"]
