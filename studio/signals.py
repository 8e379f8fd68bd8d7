"""Leaf module: synthetic road targets (ISO 8608) and target files (CSV) in and out.

Arrays of signals are (time, channels) throughout.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .errors import TargetError

__all__ = ["ISO8608_CLASSES", "iso8608_road", "read_target_csv", "write_target_csv", "check_target", "MIN_SAMPLES"]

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
        raise TargetError(f"target.road_class {road_class!r} is not an ISO 8608 class; choose from {sorted(ISO8608_CLASSES)}")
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


def read_target_csv(path, *, output_names, ts, rtol=1e-6):
    """Read a measured target: CSV with a header, first column ``t`` (s), then one column per output.

    Returns ``(t, r)`` with r (N, p) in the order of ``output_names``. Errors: missing file, header or
    column; first column not ``t``; NaN or non-numeric values; sampling time different from ``ts`` or
    non-uniform; fewer than :data:`MIN_SAMPLES` rows.
    """
    path = Path(path)
    if not path.is_file():
        raise TargetError(f"target file {str(path)!r} does not exist")
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise TargetError(f"target file {str(path)!r} is empty; expected a header 't,{','.join(output_names)}' and rows")
    header = [h.strip() for h in rows[0]]
    if header[0] != "t":
        raise TargetError(f"{path.name}: the first column must be 't' (time in s), found {header[0]!r}; header: {header}")
    missing = [o for o in output_names if o not in header[1:]]
    if missing:
        raise TargetError(
            f"{path.name}: missing column(s) {missing}; the problem's outputs are {list(output_names)} and the file "
            f"has {header[1:]}"
        )
    try:
        data = np.array([[float(c) for c in r] for r in rows[1:]], dtype=float)
    except ValueError as exc:
        raise TargetError(f"{path.name}: non-numeric value ({exc}); every entry after the header must be a number") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise TargetError(f"{path.name}: rows have a different number of entries than the header ({len(header)})")
    t = data[:, 0]
    r = data[:, [header.index(o) for o in output_names]]
    if not np.isfinite(t).all():
        raise TargetError(f"{path.name}: the time column has NaN/inf values")
    r = check_target(r, names=tuple(output_names), where=path.name)
    dt = np.diff(t)
    if np.any(np.abs(dt - ts) > rtol * ts + 1e-12):
        k = int(np.argmax(np.abs(dt - ts)))
        raise TargetError(
            f"{path.name}: sampling time {dt[k]:.6g} s at row {k + 2} differs from the problem's ts = {ts} s "
            f"(mean step {dt.mean():.6g} s); resample the file to ts or change ts in the problem"
        )
    return t, r


def write_target_csv(path, t, r, *, output_names) -> None:
    """Write ``t`` and ``r`` (N, p) as a CSV readable by :func:`read_target_csv`."""
    r = np.asarray(r, float)
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", *output_names])
        for k in range(r.shape[0]):
            w.writerow([repr(float(t[k]))] + [repr(float(v)) for v in r[k]])
