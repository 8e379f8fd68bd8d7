"""Leaf module: synthetic road targets (ISO 8608) and the check of a target array.

Measured targets are read from CSV files by :func:`studio.io.csv.read_csv`.

Arrays of signals are (time, channels) throughout. :func:`iso8608_road` gives one track;
:func:`iso8608_tracks` gives one road per drive of a multi-post rig (front/rear delayed by wheelbase /
speed, left/right with the isotropic-road coherence). The multi-track synthesis is written here with NumPy
FFTs and SciPy's Bessel function: the delay must be exact for a non-integer number of samples (a linear
phase on the record's own FFT grid, which is exact because the record is a finite sum of its harmonics),
and the lateral coherence must follow a stated model, which no road generator among the dependencies offers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.special as ssp
from numpy.typing import ArrayLike

from .errors import TargetError

__all__ = [
    "ISO8608_CLASSES",
    "iso8608_road",
    "iso8608_tracks",
    "isotropic_coherence",
    "fractional_delay",
    "check_target",
    "MIN_SAMPLES",
]

#: Geometric mean of the displacement PSD G_d(n0) at n0 = 0.1 cycles/m, in m^3 (ISO 8608:2016, Table 1).
ISO8608_CLASSES = {
    "A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6,
    "E": 4096e-6, "F": 16384e-6, "G": 65536e-6, "H": 262144e-6,
}
#: Shortest target accepted (samples).
MIN_SAMPLES = 64


def iso8608_road(*, road_class: str, speed: float, length: float, ts: float, seed: int,
                 n_min: float = 0.011, n_max: float = 2.83, waviness: float = 2.0, taper: float = 1.0) -> np.ndarray:
    """Road profile under the tyre (m) sampled in time, from the ISO 8608 displacement PSD.

    ``G_d(n) = G_d(n0) (n/n0)^(-w)``, n0 = 0.1 cycles/m, w = ``waviness`` (2 in the standard), over the
    spatial band ``[n_min, n_max]`` cycles/m (the standard's range), seen at ``speed`` m/s, so the temporal
    one-sided PSD is ``G(f) = G_d(f/v)/v``. Realised on the FFT grid of the record with unit-modulus random
    phases (seeded): every bin carries amplitude ``sqrt(2 G(f) Δf)``. A raised-cosine fade of ``taper``
    seconds at both ends starts and ends the run at rest.

    Returns
    -------
    (N,) array, N = round(length / ts)
    """
    if road_class not in ISO8608_CLASSES:
        raise TargetError(
            f"target.road_class {road_class!r} is not an ISO 8608 class; choose from {sorted(ISO8608_CLASSES)}"
        )
    if not (speed > 0 and length > 0 and ts > 0):
        raise TargetError(f"target speed, length and ts must be positive, got {speed}, {length}, {ts}")
    N = int(round(length / ts))
    if N < MIN_SAMPLES:
        raise TargetError(f"target length {length} s gives {N} samples at ts = {ts}; at least {MIN_SAMPLES} are needed")
    rng = np.random.default_rng(seed)
    f = np.fft.rfftfreq(N, ts)
    df = 1.0 / (N * ts)
    n = f / speed
    G = np.zeros_like(f)
    band = (n >= n_min) & (n <= n_max) & (f > 0) & (f < 0.5 / ts)
    G[band] = ISO8608_CLASSES[road_class] * (n[band] / 0.1) ** (-waviness) / speed
    amp = np.sqrt(2.0 * G * df)
    phase = rng.uniform(0.0, 2 * np.pi, size=f.size)
    spec = amp * np.exp(1j * phase) * N / 2.0
    z = np.fft.irfft(spec, n=N)
    if taper > 0:
        k = min(int(round(taper / ts)), N // 4)
        w = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, k))
        z[:k] *= w
        z[N - k :] *= w[::-1]
    return z


def isotropic_coherence(n: ArrayLike, distance: float, *, waviness: float = 2.0) -> np.ndarray:
    """Coherence function of two parallel tracks of an isotropic road, ``ρ(n) = G_lr(n) / G_d(n)``.

    For a homogeneous isotropic road whose single-track displacement PSD is ``G_d(n) ∝ n^(-w)`` (ISO 8608
    form), the two-dimensional spectrum is ``∝ κ^(-(w+1))`` and integrating it along the cross-track
    wavenumber gives (Dodds & Robson 1973, "The description of road surface roughness", J. Sound Vib.
    31(2):175-183; the form used in vehicle dynamics texts, e.g. Mitschke & Wallentowitz)::

        ρ(n) = 2^(1-ν) / Γ(ν) · (2π n B)^ν K_ν(2π n B),    ν = w / 2

    with B the lateral distance of the tracks (m), n the spatial frequency (cycles/m) and K_ν the modified
    Bessel function of the second kind. For w = 2: ``ρ = 2π n B K_1(2π n B)``. ρ is real (the tracks are
    in phase on average), 1 at n = 0 and falls to 0 at short wavelengths; the magnitude-squared coherence
    is ``ρ²``.

    Parameters
    ----------
    n : array of spatial frequencies (cycles/m), >= 0
    distance : float, lateral distance of the two tracks (m), >= 0
    waviness : float, the exponent w of ISO 8608 (2 in the standard)
    """
    n = np.asarray(n, dtype=float)
    if not (distance >= 0):
        raise TargetError(f"track distance must be >= 0 m, got {distance}")
    if not (waviness > 0):
        raise TargetError(f"waviness must be > 0, got {waviness}")
    nu = 0.5 * float(waviness)
    x = 2 * np.pi * np.abs(n) * float(distance)
    out = np.ones_like(x)
    pos = x > 0
    with np.errstate(under="ignore"):
        out[pos] = 2 ** (1 - nu) / ssp.gamma(nu) * x[pos] ** nu * ssp.kv(nu, x[pos])
    return np.clip(np.nan_to_num(out, nan=0.0), 0.0, 1.0)


def fractional_delay(x: ArrayLike, delay_samples: float) -> np.ndarray:
    """Delay a periodic record by a real number of samples, exactly: ``y[k] = x(k - d)``.

    ``x`` (N,) or (N, c) is read as the trigonometric polynomial of its DFT (one period of a periodic,
    band-limited signal: exactly what :func:`iso8608_road` synthesises before its taper), and each bin is
    multiplied by ``exp(-2πi f d)``. A sinusoid on a DFT bin is delayed exactly; an integer d is
    ``np.roll(x, d)``. The Nyquist bin of an even N, whose delayed version is not real, must be empty
    (ISO 8608 roads leave it empty); it is kept as its real part.
    """
    x = np.asarray(x, dtype=float)
    N = x.shape[0]
    X = np.fft.rfft(x, axis=0)
    k = np.arange(X.shape[0]).reshape((-1,) + (1,) * (x.ndim - 1))
    X = X * np.exp(-2j * np.pi * k * float(delay_samples) / N)
    if N % 2 == 0:
        X[-1] = X[-1].real
    return np.fft.irfft(X, n=N, axis=0)


def iso8608_tracks(*, road_class: str, speed: float, length: float, ts: float, seed: int,
                   positions: Sequence[tuple[float, float]], n_min: float = 0.011, n_max: float = 2.83,
                   waviness: float = 2.0, taper: float = 1.0) -> np.ndarray:
    """One ISO 8608 road per drive of a multi-post rig, shaped (N, m), m = ``len(positions)``.

    Parameters
    ----------
    positions : sequence of (x, y) pairs, one per drive, m
        ``x``: distance (m) of the wheel behind the first axle (0 for the front, the wheelbase for the rear);
        ``y``: lateral position (m, left positive). Half car (two-post): ``[(0, 0), (L, 0)]``; full car
        (four-poster, order fl, fr, rl, rr as :func:`studio.plant.full_car`):
        ``[(0, t_f), (0, -t_f), (L, t_r), (L, -t_r)]``.
    road_class, speed, length, ts, seed, n_min, n_max, waviness, taper
        As :func:`iso8608_road`; ``seed`` fixes every track.

    How the tracks are made
    -----------------------
    * Lateral lines: the distinct values of y, in order of first appearance. The first line is
      ``iso8608_road(..., taper=0)`` with the same ``seed``; each further line j draws an independent
      realisation (same PSD, phases from ``SeedSequence(seed).spawn``) and, per FFT bin, the lines are
      mixed by the Cholesky factor of the coherence matrix ``R_ij = ρ(n, |y_i - y_j|)`` of
      :func:`isotropic_coherence` (Dodds & Robson's isotropic road). For two lines this is
      ``right = ρ·left + sqrt(1 - ρ²)·independent``: its PSD is the class PSD (in expectation) and its
      magnitude-squared coherence with the left line is ``ρ²``.
    * Longitudinal offsets: the wheel at x sees the road of its line ``x / speed`` seconds after the front,
      applied by :func:`fractional_delay` (exact for a non-integer number of samples; the road before the
      start of the record is its periodic continuation, itself a realisation of the same process).
    * Then the raised-cosine fade of ``taper`` seconds is applied to every track, so the run starts and
      ends at rest on every post (the delay relation holds exactly outside the fades).

    With one drive at (0, 0) the result is ``iso8608_road(...)[:, None]`` bit for bit.

    Returns
    -------
    (N, m) array of post displacements (m), N = round(length / ts)
    """
    try:
        pos = np.asarray(positions, dtype=float)
    except (TypeError, ValueError):
        raise TargetError(f"target positions must be (x, y) pairs in m, got {positions!r:.80}") from None
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1 or not np.isfinite(pos).all():
        raise TargetError(
            f"target positions must be a list of (x, y) pairs in m, one per drive (e.g. [[0, 0], [2.6, 0]] for a "
            f"two-post rig), got {positions!r:.80}"
        )
    common = dict(road_class=road_class, speed=speed, length=length, ts=ts, n_min=n_min, n_max=n_max,
                  waviness=waviness)
    base = iso8608_road(seed=seed, taper=0.0, **common)
    N = base.size
    lines, line_of = [], []
    for y in pos[:, 1]:
        for j, yl in enumerate(lines):
            if y == yl:
                line_of.append(j)
                break
        else:
            lines.append(float(y))
            line_of.append(len(lines) - 1)
    if len(lines) == 1:
        roads = base[:, None]
    else:
        children = np.random.SeedSequence(seed).spawn(len(lines) - 1)
        indep = [np.fft.rfft(base)] + [
            np.fft.rfft(iso8608_road(seed=int(ch.generate_state(1)[0]), taper=0.0, **common)) for ch in children
        ]
        E = np.array(indep)  # (lines, bins)
        f = np.fft.rfftfreq(N, ts)
        n = f / speed
        yl = np.array(lines)
        R = np.empty((f.size, len(lines), len(lines)))
        for a in range(len(lines)):
            for b in range(len(lines)):
                R[:, a, b] = isotropic_coherence(n, abs(yl[a] - yl[b]), waviness=waviness)
        # Cholesky per bin; a tiny ridge keeps bins where two lines are fully coherent (n -> 0) factorable
        Lc = np.linalg.cholesky(R + 1e-12 * np.eye(len(lines)))
        mixed = np.einsum("kab,bk->ak", Lc, E)
        roads = np.fft.irfft(mixed, n=N, axis=1).T
        roads[:, 0] = base  # the first line is the single-track road exactly
    out = np.empty((N, pos.shape[0]))
    for i, (x, _) in enumerate(pos):
        z = roads[:, line_of[i]]
        out[:, i] = z if x == 0 else fractional_delay(z, x / speed / ts)
    if taper > 0:
        # the same fade as iso8608_road, so a single drive at (0, 0) reproduces it bit for bit
        k = min(int(round(taper / ts)), N // 4)
        w = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, k))
        out[:k] *= w[:, None]
        out[N - k :] *= w[::-1, None]
    return out


def check_target(r: ArrayLike, *, names: Sequence[str], where: str = "target") -> np.ndarray:
    """Validate a target array (N, p): finite, long enough, one column per output."""
    r = np.asarray(r, dtype=float)
    if r.ndim != 2 or r.shape[1] != len(names):
        raise TargetError(f"{where} has shape {r.shape}, expected (N, {len(names)}) for outputs {list(names)}")
    bad = ~np.isfinite(r)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise TargetError(
            f"{where} has {int(bad.sum())} NaN/inf values (first at sample {k}, column {names[j]!r}); "
            f"fill or cut the gaps before using it as a target"
        )
    if r.shape[0] < MIN_SAMPLES:
        raise TargetError(f"{where} has {r.shape[0]} samples; at least {MIN_SAMPLES} are needed")
    spread = np.std(r, axis=0)
    flat = [names[j] for j in range(r.shape[1]) if not spread[j] > 1e-12 * max(np.abs(r[:, j]).max(), 1e-300)]
    if flat:
        raise TargetError(f"{where}: channel(s) {flat} do not vary (constant or all zero); there is nothing to track "
                          f"and VAF is undefined: give a target with content on every output (a synthetic road "
                          f"with a positive speed and a spatial band the sampling rate resolves)")
    return r
