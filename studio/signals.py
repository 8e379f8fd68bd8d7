"""Leaf module: synthetic road targets (ISO 8608) and the check of a target array.

Measured targets are read from CSV files by :func:`studio.io.csv.read_csv`.

Arrays of signals are (time, channels) throughout.
"""

from __future__ import annotations

import numpy as np

from .errors import TargetError

__all__ = ["ISO8608_CLASSES", "iso8608_road", "check_target", "MIN_SAMPLES"]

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


def check_target(r, *, names, where="target") -> np.ndarray:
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
    return r
