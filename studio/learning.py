"""Run-to-run learning of the feed-forward drive on the closed loop: norm-optimal iterative learning control.

A run plays the drive ``u_k`` with the law in the loop and measures ``y_k``; its error ``e_k = r - y_k``.
The loop from ``u_ff`` to ``y`` is the closed loop of :func:`studio.loop.closed_loop` (plant + law, THE
builder; the target enters too, but it is the same in every run and cancels in the run-to-run change), a
lifted map ``T`` over the record: ``y_{k+1} = y_k + T (u_{k+1} - u_k)``, so ``e_{k+1} = e_k - T Δu``. The
next drive minimises (Amann, Owens & Rogers 1996)

    J(Δu) = ||F e_k - T̂ Δu||²_Q + λ ||Δu||²,        u_{k+1} = u_k + F Δu*   (F Δu*, and F² in the maps
                                                                           below: both pass the filter)

with ``T̂`` the loop on the design model, ``Q = diag(1 / var r)`` (the feed-forward's default weights) and
``F`` the Q-filter below. This is an LQ tracking problem of the closed loop with target ``F e_k``: it is
solved by the package's structured Riccati recursion (:func:`studio.feedforward.feedforward`,
``method="lq_tracking"``: exact finite horizon, linear in N), never by forming T̂. ``λ = reg g²`` with ``g``
the peak gain of ``Q^½ T̂`` (the feed-forward's dimensionless convention).

Noise and trust: measured responses carry sensor noise, and the design model is wrong where the rig has
dynamics it lacks (an actuator, fast modes). ``F`` is a zero-phase band-pass (FFT of the zero-padded record,
raised-cosine edges of a quarter of an octave) over the *learning band*: the error outside it is neither
learned from nor acted on, so the learning does not chase the noise above the target's content. The model is
corrected from the run's own data (:func:`correction_of_run`): the closed loop's FRF ``T̃`` estimated from the
run (H1, :func:`studio.frf.estimate_frf`, from the plant input the loop applied, ``u_ff + u_fb`` rebuilt from
the measured response and the known law, to the measured response; then ``T̃ = (I - G̃ K)^-1 G̃``) gives
``M = (T̂ᴴQT̂)^-1 T̂ᴴQ T̃`` where the coherence is at least :data:`COHERENCE_MIN`, and the solved change is
played as ``M^-1 Δv`` so that the rig's loop ``≈ T̂ M`` responds as the model was solved for. Above the
target's main content, learning stops at the first frequency where the coherence falls below that level.

Convergence (:func:`convergence`): in the frequency domain (the stationary limit of the lifted maps) the
learning map is ``L(ω) = F(ω) (T̂ᴴQT̂ + λI)^-1 T̂ᴴQ`` and the drive iterates by ``u_{k+1} - u* = (I - L T(θ))
(u_k - u*)``; the error map ``I - T(θ) L`` has the same eigenvalues besides 1 (on the errors no drive can
reach when p > m, which it leaves as they are). Monotone convergence over the box holds where
``σ_max(I - L(ω) T(θ, ω)) < 1`` for every plant θ of the box: checked on a dense frequency grid at the box's
points (model, system, vertices), stated as such (not a certificate between grid points). Towards 0 Hz the
grid stops at its first point (Nyquist / 4096): a loop whose gain from the drive vanishes at z = 1 (velocity
and acceleration outputs) has a map tending to 1 there, which no finite record resolves. ``λ`` is chosen from
a ladder (:data:`REG_LADDER`) as the one that is monotone over the box and gives the smallest worst case over
the box of the next run's error (:attr:`Convergence.error_factor`, this run's error spectrum through the map
at every box point). The correction ``M`` is taken common to the box's plants (the rig's unmodelled dynamics);
with one drive it commutes, so the box statement of the corrected law is that of the map ``I - L T(θ)``; the
run's own FRF is checked with the correction (``I - M^-1 L T̃``, :attr:`Convergence.data_factor`).

Noise costs: the learning acts on the filtered error of one run, noise included, so the next run carries the
previous run's in-band noise through ``T L`` (about the noise itself where ``T L ≈ 1``): an exactly known plant
settles after one update at the noise level per output and does not drift (tests/test_learning.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .discretize import readonly
from .errors import DimensionError, TargetError
from .feedforward import feedforward, peak_gain
from .frf import estimate_frf, frf_of_model
from .loop import closed_loop
from .lti import lsim

if TYPE_CHECKING:
    from .discretize import DiscretePlant
    from .smc import Controller

__all__ = [
    "LoopModel",
    "Convergence",
    "LearningStep",
    "REG_LADDER",
    "loop_model",
    "q_filter",
    "band_limit",
    "learning_map",
    "convergence",
    "choose_reg",
    "loop_frf_from_run",
    "COHERENCE_MIN",
    "Correction",
    "correction_of_run",
    "learning_step",
    "feedback_of_run",
]

#: dimensionless drive-change weights tried (λ = reg g²); the one with the smallest worst case is used
REG_LADDER = tuple(10.0 ** k for k in np.arange(-6.0, 0.5, 0.5))
#: frequencies of the convergence grid (uniform from 0 to Nyquist)
GRID = 4097
#: the Q-filter's raised-cosine edges span this factor in frequency (a quarter octave)
EDGE = 2.0 ** 0.25


@dataclass(frozen=True)
class LoopModel:
    """The closed loop from ``u_ff`` (m) to ``y`` (p): ``χ[k+1] = A χ + B u_ff``, ``y = C χ`` (D = 0)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Ts: float

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def p(self) -> int:
        return self.C.shape[0]

    def frf(self, freqs: ArrayLike) -> np.ndarray:
        """(F, p, m) frequency response."""
        return frf_of_model(self.A, self.B, self.C, None, ts=self.Ts, freqs=freqs)

    def response(self, u: ArrayLike) -> np.ndarray:
        """(N, p) response from rest to ``u`` (N, m)."""
        y, _ = lsim(self.A, self.B, self.C, np.zeros((self.p, self.m)), np.asarray(u, float))
        return y


def loop_model(plant: DiscretePlant, controller: Controller | None) -> LoopModel:
    """The loop ``u_ff -> y`` of ``plant`` (A, B, C, Ts) with ``controller`` (None: open loop), built by
    :func:`studio.loop.closed_loop`."""
    cl = closed_loop(plant.A, plant.B, plant.C, controller)
    return LoopModel(A=readonly(cl.A), B=readonly(np.array(cl.B[:, : cl.m])), C=readonly(np.array(cl.C[: cl.p])),
                     Ts=float(plant.Ts))


def q_filter(freqs: ArrayLike, band: tuple[float, float]) -> np.ndarray:
    """Real gain of the zero-phase Q-filter at ``freqs`` Hz: 1 in ``band``, raised-cosine edges spanning
    :data:`EDGE` outside it (in log frequency), 0 beyond. A band starting at 0 Hz has no lower edge."""
    f = np.abs(np.asarray(freqs, float))
    lo, hi = float(band[0]), float(band[1])
    F = np.ones_like(f)
    up = (f > hi)
    x = np.clip(np.log(np.maximum(f[up], 1e-300) / hi) / math.log(EDGE), 0.0, 1.0)
    F[up] = 0.5 * (1 + np.cos(np.pi * x))
    if lo > 0:
        dn = f < lo
        x = np.clip(np.log(lo / np.maximum(f[dn], 1e-300)) / math.log(EDGE), 0.0, 1.0)
        F[dn] = 0.5 * (1 + np.cos(np.pi * x))
    return F


def band_limit(x: ArrayLike, ts: float, band: tuple[float, float]) -> np.ndarray:
    """``x`` (N, c) through the Q-filter: FFT of the record zero-padded to twice its length (no wrap-around
    of the response into the start), times :func:`q_filter`, inverse FFT."""
    x = np.asarray(x, float)
    N = x.shape[0]
    n = 2 * N
    X = np.fft.rfft(x, n=n, axis=0)
    X *= q_filter(np.fft.rfftfreq(n, ts), band)[:, None]
    return np.fft.irfft(X, n=n, axis=0)[:N]


def _lam(loop: LoopModel, Q, reg) -> float:
    Wh = np.sqrt(np.asarray(Q, float))
    g = peak_gain(loop.A, loop.B, Wh @ loop.C)
    return float(reg) * g * g


def learning_map(T_hat: np.ndarray, Q: np.ndarray, lam: float, F: ArrayLike) -> np.ndarray:
    """``L(ω) = F(ω) (T̂ᴴQT̂ + λI)^-1 T̂ᴴQ``, (F, m, p), from the model's FRF ``T_hat`` (F, p, m)."""
    Th = np.conj(np.swapaxes(T_hat, 1, 2))
    m = T_hat.shape[2]
    H = Th @ Q[None] @ T_hat + lam * np.eye(m)[None]
    return np.asarray(F)[:, None, None] * np.linalg.solve(H, Th @ Q[None])


def _gain(L, T) -> np.ndarray:
    """σ_max(I - L T) per frequency, (F,)."""
    m = L.shape[1]
    if m == 1:  # one drive: the map is a number per frequency (and batched SVDs of 1 x 1 matrices are slow)
        return np.abs(1.0 - np.einsum("fj,fj->f", L[:, 0, :], T[:, :, 0]))
    return np.linalg.svd(np.eye(m)[None] - L @ T, compute_uv=False)[:, 0]


@dataclass(frozen=True)
class Convergence:
    """The convergence statement of the learning law over the box (module docstring).

    Attributes
    ----------
    reg, lam : the drive-change weight used (dimensionless, and λ = reg g²)
    band : learning band (lo, hi) Hz
    factor : largest σ_max(I - L T(θ)) over the box's points and the grid frequencies inside the band
    monotone_below : highest frequency up to which (from the band's lower edge) the map is a contraction at
        every point of the box
    worst_gain : largest gain over the whole grid (1 where the learning is off: the error is left as it is)
    data_factor : the same gain with the loop's FRF estimated from the run (with its correction), or None
    error_factor : the largest ratio over the box of the next run's error to this run's, in the band
        (``||Q^½ (I - T(θ) L) e|| / ||Q^½ e||`` over the record's spectrum), or None without an error
    points, frequencies : how many box points and grid frequencies the statement rests on
    """

    reg: float
    lam: float
    band: tuple[float, float]
    factor: float
    monotone_below: float
    worst_gain: float
    points: int
    frequencies: int
    data_factor: float | None = None
    error_factor: float | None = None

    @property
    def holds(self) -> bool:
        return self.factor < 1.0

    def words(self) -> str:
        lo, hi = self.band
        where = f"{lo:.3g}-{hi:.3g} Hz" if lo > 0 else f"below {hi:.3g} Hz"
        up = math.ceil(self.factor * 1000) / 1000
        head = (f"monotone over the box in {where}, largest gain {up:.3f} per frequency" if self.holds else
                f"NOT monotone over the box in {where}: gain up to {self.factor:.3f} (contraction only below "
                f"{self.monotone_below:.3g} Hz)")
        if self.error_factor is not None:
            head += (f"; contraction factor <= {math.ceil(self.error_factor * 100) / 100:.2f} on this run's error "
                     f"(the next run's error in the band at most that fraction of this one's at every box point)")
        data = ("" if self.data_factor is None else
                f"; with the loop's FRF from this run: factor {math.ceil(self.data_factor * 100) / 100:.2f}")
        return (head + data + f" (largest singular value of I - L T(theta), {self.frequencies} frequencies x "
                f"{self.points} box points: model, system, vertices; a grid check, not a proof between its points; "
                f"outside the band the learning is off, gain 1; drive-change weight reg = {self.reg:.3g})")

    def as_dict(self) -> dict:
        return {"reg": self.reg, "lam": self.lam, "band": list(self.band), "factor": self.factor,
                "monotone_below_hz": self.monotone_below, "worst_gain": self.worst_gain, "holds": self.holds,
                "data_factor": self.data_factor, "error_factor": self.error_factor, "points": self.points,
                "frequencies": self.frequencies,
                "statement": self.words()}


def _grid(ts) -> np.ndarray:
    return np.linspace(0.0, 0.5 / ts, GRID)[1:]  # z = 1 excluded (the loop may have a mode there)


def _frfs(model_loop: LoopModel, loops: Sequence[LoopModel]):
    f = _grid(model_loop.Ts)
    return f, model_loop.frf(f), [lp.frf(f) for lp in loops]


def convergence(model_loop: LoopModel, loops: Sequence[LoopModel], *, Q: ArrayLike, reg: float,
                band: tuple[float, float],
                data: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                frfs: tuple[np.ndarray, np.ndarray, Sequence[np.ndarray]] | None = None,
                correction: Correction | None = None,
                error: tuple[np.ndarray, np.ndarray, np.ndarray, Sequence[np.ndarray]] | None = None) -> Convergence:
    """The statement for one ``reg``: gains on the dense grid at every loop of ``loops`` (the box's points).

    ``data``: ``(freqs, T_tilde, ...)`` the loop's FRF estimated from a run (its own frequencies), checked
    too, with the run's ``correction`` (:class:`Correction`: the map ``I - M^-1 L T̃``) when given. ``frfs``:
    the grid and the FRFs of the model and of ``loops`` when already computed. ``error``: ``(E, fe, T_hat_e,
    T_box_e)`` the spectrum of this run's error (:func:`_error_spectrum`) for :attr:`Convergence.error_factor`.
    """
    Q = np.asarray(Q, float)
    f, T_hat, T_box = frfs if frfs is not None else _frfs(model_loop, loops)
    lam = _lam(model_loop, Q, reg)
    F = q_filter(f, band) ** 2  # the error and the drive change both pass the filter
    L = learning_map(T_hat, Q, lam, F)
    gains = np.max([_gain(L, T) for T in T_box], axis=0)
    inside = (f >= band[0]) & (f <= band[1])
    factor = float(gains[inside].max()) if inside.any() else 1.0
    bad = np.nonzero((gains >= 1.0) & (f >= band[0]))[0]
    below = float(f[bad[0]]) if bad.size else float(f[-1])
    dfac = None
    if data is not None:
        fd, Td = data[0], data[1]
        sel = (fd >= band[0]) & (fd <= band[1])
        if sel.any():
            Ld = learning_map(model_loop.frf(fd[sel]), Q, lam, q_filter(fd[sel], band) ** 2)
            if correction is not None:
                Ld = correction.inverse_at(fd[sel]) @ Ld
            dfac = float(_gain(Ld, Td[sel]).max())
    efac = None
    if error is not None:
        E, fe, The, Tbe = error
        Le = learning_map(The, Q, lam, q_filter(fe, band) ** 2)
        Qh = np.sqrt(Q)
        base = np.sum(np.abs(E @ Qh) ** 2)
        worst = 0.0
        for Tb in Tbe:
            nxt = E - np.einsum("fij,fj->fi", Tb @ Le, E)
            worst = max(worst, float(np.sum(np.abs(nxt @ Qh) ** 2)))
        efac = math.sqrt(worst / base) if base > 0 else 0.0
    return Convergence(reg=float(reg), lam=lam, band=(float(band[0]), float(band[1])), factor=factor,
                       monotone_below=below, worst_gain=float(gains.max()), points=len(T_box),
                       frequencies=int(f.size), data_factor=dfac, error_factor=efac)


def _error_spectrum(model_loop: LoopModel, loops: Sequence[LoopModel], e, band):
    """The spectrum of the error ``e`` (N, p) on the padded FFT grid inside the band's filter, with the FRFs
    of the model and of ``loops`` there."""
    e = np.asarray(e, float)
    n = 2 * e.shape[0]
    fe = np.fft.rfftfreq(n, model_loop.Ts)
    E = np.fft.rfft(e, n=n, axis=0)
    sel = (q_filter(fe, band) > 0) & (fe > 0)
    fe, E = fe[sel], E[sel]
    return E, fe, model_loop.frf(fe), [lp.frf(fe) for lp in loops]


def choose_reg(model_loop: LoopModel, loops: Sequence[LoopModel], *, Q: ArrayLike, band: tuple[float, float],
               data: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, correction: Correction | None = None,
               error: ArrayLike | None = None, ladder: Sequence[float] = REG_LADDER) -> Convergence:
    """The ``reg`` of ``ladder`` for which the map is monotone over the box and which gives the smallest
    worst case over the box: of the next run's error when this run's ``error`` (N, p) is given, else of the
    largest gain per frequency in the band; its :class:`Convergence`. When no ``reg`` is monotone, the one
    with the smallest largest gain (the statement then says NOT monotone)."""
    frfs = _frfs(model_loop, loops)
    spec = _error_spectrum(model_loop, loops, error, band) if error is not None else None
    best = None
    for reg in ladder:
        c = convergence(model_loop, loops, Q=Q, reg=reg, band=band, data=data, frfs=frfs, correction=correction,
                        error=spec)
        score = (0 if c.holds else 1, c.error_factor if c.error_factor is not None else c.factor, c.factor)
        if best is None or score < best[0]:
            best = (score, c)
    return best[1]


def feedback_of_run(controller: Controller | None, y: ArrayLike, r: ArrayLike) -> np.ndarray:
    """``u_fb`` (N, m) the law applied during a run: the controller (from rest) on ``e_y = y - r``."""
    if controller is None:
        return np.zeros((np.asarray(y).shape[0], 0))
    e = np.asarray(y, float) - np.asarray(r, float)
    u, _ = lsim(controller.Ak, controller.Bk, controller.Ck, controller.Dk, e)
    return u


#: bins per frequency the FRF of a run resolves: each frequency takes the shortest Welch segments whose bin width
#: is at most f / RESOLUTION (the most averages that still resolve it), from 256 samples up to half the record
RESOLUTION = 8


def _h1(u, y, ts, nperseg):
    est = estimate_frf(u, y, ts=ts, nperseg=nperseg)
    return np.asarray(est.freqs), np.asarray(est.H), np.asarray(est.coherence)


def loop_frf_from_run(controller: Controller | None, u_ff: ArrayLike, y: ArrayLike, r: ArrayLike, *, ts: float,
                      nperseg: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(freqs, T̃ (F, p, m), coherence (F, p))``: the closed loop's FRF from one run's own data.

    The plant input the loop applied, ``u = u_ff + u_fb`` (``u_fb`` rebuilt from the measured ``y``), gives
    the plant's H1 estimate ``G̃`` (:func:`studio.frf.estimate_frf`), closed with the law's FRF ``K``:
    ``T̃ = (I - G̃ K)^-1 G̃`` (the interconnection of :func:`studio.loop.closed_loop`, ``u_fb = K (y - r)``).
    Sensor noise fed back by the law biases ``G̃`` where it dominates the response; the coherence says where.
    Resolution in constant proportion to the frequency (:data:`RESOLUTION`): segments of 256 samples at the
    high frequencies (many averages), up to two thirds of the record at the low ones (``nperseg`` fixes one
    length).
    Measured on the simulated campaign (benchmarks/iterate.py, direct law, system point): 256-sample segments
    only give 99.49 / 99.59 % in run 2 (from 91.7 / 90.6), the resolution rule 99.95 / 99.93.
    """
    u_ff = np.asarray(u_ff, float)
    u = u_ff + (feedback_of_run(controller, y, r) if controller is not None else 0.0)
    N = u.shape[0]
    if nperseg is not None:
        levels = [int(nperseg)]
    else:
        levels = [256]
        while 3 * levels[-1] <= N:  # the longest: two segments overlapping by half, at least
            levels.append(levels[-1] * 2)
        levels = [n for n in levels if n <= N] or [max(16, N // 2)]
    parts = [_h1(u, y, ts, n) for n in levels]
    fs, Gs, cs = [], [], []
    for j, (f, G, c) in enumerate(parts):
        df = 1.0 / (levels[j] * ts)
        finer = 1.0 / (levels[j - 1] * ts) if j > 0 else None  # the next shorter segments' bin width
        keep = f > 0  # not at z = 1, where a law with an integrator (the estimator) has its pole
        if finer is not None:
            keep &= f < RESOLUTION * finer  # the shorter segments resolve the frequencies above
        if j < len(parts) - 1:
            keep &= f >= RESOLUTION * df
        fs.append(f[keep])
        Gs.append(G[keep])
        cs.append(c[keep])
    order = np.argsort(np.concatenate(fs), kind="stable")
    f = np.concatenate(fs)[order]
    G = np.concatenate(Gs)[order]
    coh = np.concatenate(cs)[order]
    p = G.shape[1]
    if controller is None:
        return f, G, coh
    K = frf_of_model(controller.Ak, controller.Bk, controller.Ck, controller.Dk, ts=ts, freqs=f)
    T = np.linalg.solve(np.eye(p)[None] - G @ K, G)
    return f, T, coh


@dataclass(frozen=True)
class Correction:
    """The model's correction from a run's own data: ``T̃ ≈ T̂ M`` with ``M = (T̂ᴴQT̂)^-1 T̂ᴴQ T̃`` (m, m) per
    frequency, used where the coherence of every output is at least ``coherence_min`` (``used``), the
    identity elsewhere; ``band`` is the learning band cut where the coherence stays low."""

    freqs: np.ndarray
    M: np.ndarray
    used: np.ndarray
    band: tuple[float, float]
    coherence_min: float

    def inverse_at(self, f: np.ndarray) -> np.ndarray:
        """``M^-1`` (F, m, m) at the frequencies ``f`` (linear interpolation; the identity where unused)."""
        m = self.M.shape[1]
        Minv = np.where(self.used[:, None, None], np.linalg.inv(self.M), np.eye(m)[None])
        out = np.empty((len(f), m, m), complex)
        for i in range(m):
            for j in range(m):
                out[:, i, j] = (np.interp(f, self.freqs, Minv[:, i, j].real, left=float(i == j), right=float(i == j))
                                + 1j * np.interp(f, self.freqs, Minv[:, i, j].imag, left=0.0, right=0.0))
        return out

    def as_dict(self) -> dict:
        f, used = self.freqs, self.used
        big = np.abs(self.M[:, 0, 0] - 1.0) if self.M.shape[1] == 1 else np.linalg.norm(self.M - np.eye(
            self.M.shape[1])[None], ord=2, axis=(1, 2))
        k = int(np.argmax(np.where(used, big, -1.0)))
        return {"band": list(self.band), "coherence_min": self.coherence_min,
                "frequencies_used": int(used.sum()), "frequencies": int(f.size),
                "largest_correction": float(big[k]) if used.any() else 0.0,
                "largest_correction_at_hz": float(f[k]) if used.any() else None}


#: coherence (every output) from which the run's FRF corrects the model; below it the run cannot tell the
#: model's error from the noise (measured on the simulated campaign: 0.9 stops learning at 22-29 Hz, 0.7 at 28-35)
COHERENCE_MIN = 0.7


def correction_of_run(model_loop: LoopModel, data: tuple[np.ndarray, np.ndarray, np.ndarray], *, Q: ArrayLike,
                      band: tuple[float, float], coherence_min: float = COHERENCE_MIN) -> Correction:
    """The :class:`Correction` of the design model's loop from the run's FRF ``data`` = ``(freqs, T̃,
    coherence)`` (:func:`loop_frf_from_run`). The learning band is cut at the first frequency above the
    target's main content (the band's geometric centre) where the coherence of some output falls below
    ``coherence_min``: there the run cannot tell the model's error from noise, so nothing is learned."""
    fd, Td, coh = data
    Q = np.asarray(Q, float)
    Th = model_loop.frf(fd)
    ThH = np.conj(np.swapaxes(Th, 1, 2))
    M = np.linalg.solve(ThH @ Q[None] @ Th, ThH @ Q[None] @ Td)
    good = np.min(coh, axis=1) >= coherence_min
    lo, hi = float(band[0]), float(band[1])
    centre = math.sqrt(max(lo, fd[0]) * hi)
    low_coh = np.nonzero(~good & (fd > centre) & (fd <= hi))[0]
    if low_coh.size:
        hi = float(fd[low_coh[0]]) / EDGE
    return Correction(freqs=readonly(fd), M=readonly(M, complex), used=readonly(good & (fd <= hi * EDGE), bool),
                      band=(lo, hi), coherence_min=float(coherence_min))


@dataclass(frozen=True)
class LearningStep:
    """One learning update: the next drive and what the model predicts it gives.

    u_next (N, m) : the next feed-forward; du (N, m) its change; y_pred (N, p) : measured y + T̂ du
    reg, lam, band : the weight and the learning band used; solver : the Riccati solve's report
    """

    u_next: np.ndarray
    du: np.ndarray
    y_pred: np.ndarray
    reg: float
    lam: float
    band: tuple[float, float]
    solver: Mapping


def _apply(x, ts, gain_at):
    """``x`` (N, m) through the zero-phase frequency-domain map ``gain_at(f) -> (F, m, m)`` (padded FFT)."""
    N = x.shape[0]
    n = 2 * N
    X = np.fft.rfft(x, n=n, axis=0)
    G = gain_at(np.fft.rfftfreq(n, ts))
    return np.fft.irfft(np.einsum("fij,fj->fi", G, X), n=n, axis=0)[:N]


def learning_step(model_loop: LoopModel, u: ArrayLike, y: ArrayLike, r: ArrayLike, *, Q: ArrayLike, reg: float,
                  band: tuple[float, float], correction: Correction | None = None) -> LearningStep:
    """The norm-optimal update from one run (module docstring): ``u`` (N, m) the drive played, ``y`` (N, p)
    the response measured, ``r`` (N, p) the target. With a ``correction`` the solved change ``Δv`` is played
    as ``Δu = M^-1 Δv`` so that the rig's loop ``T̂ M`` gives the change ``T̂ Δv`` the model was solved for,
    and the learning band is the correction's."""
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    r = np.asarray(r, float)
    N = r.shape[0]
    if u.shape != (N, model_loop.m) or y.shape != (N, model_loop.p):
        raise DimensionError(f"drive {u.shape}, response {y.shape} and target {r.shape} must cover the same "
                             f"{N} samples with m = {model_loop.m} drives and p = {model_loop.p} outputs")
    if not (np.isfinite(u).all() and np.isfinite(y).all()):
        raise TargetError("the drive or the response holds NaN/inf")
    if correction is not None:
        band = correction.band
    e = band_limit(r - y, model_loop.Ts, band)
    d = feedforward(model_loop, e, method="lq_tracking", weights=np.asarray(Q, float), reg=reg)
    dv = band_limit(np.asarray(d.u_ff), model_loop.Ts, band)
    y_pred = y + model_loop.response(dv)  # the change the model was solved for (what the corrected loop gives)
    du = dv if correction is None else _apply(dv, model_loop.Ts, correction.inverse_at)
    return LearningStep(u_next=readonly(u + du), du=readonly(du), y_pred=readonly(y_pred), reg=float(reg),
                        lam=float(d.report.lam), band=(float(band[0]), float(band[1])),
                        solver=MappingProxyType(dict(d.report.solver)))
