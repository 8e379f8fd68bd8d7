"""Leaf module: ride-comfort and rig-engineering metrics of tracking runs (single runs and batches).

* ISO 2631-1 frequency weighting ``W_k`` (vertical whole-body vibration, seated) from the standard's
  analogue definition (ISO 2631-1:1997, Annex A): band limiting (2nd-order Butterworth high pass at
  0.4 Hz and low pass at 100 Hz), acceleration-velocity transition (f3 = f4 = 12.5 Hz, Q4 = 0.63) and
  upward step (f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91). It is applied in the frequency domain
  (FFT of the zero-padded record times the complex analogue response), not by a discretised filter: at
  Ts = 5 ms the 100 Hz band limit sits exactly at the Nyquist frequency, where a bilinear transform
  cannot place it even with prewarping. The gains match the standard's table :data:`WK_TABLE` to
  0.3 % (the table has three significant digits), see tests/test_comfort.py.
* Error spectra: Welch PSD of the tracking error on an evaluation band, its band RMS, and the error's
  band power relative to the target's in dB, the quantities drive-file iteration is judged by
  (docs/methods.md §6, step 5).
* Per-output tracking metrics (VAF as docs/paper.md defines it, :func:`studio.metrics.vaf`; RMS and peak
  error, relative RMS error) and drive metrics (RMS, peak, stroke = max - min, velocity), for one run
  ``(N, channels)`` or a batch ``(S, N, channels)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.signal
from numpy.typing import ArrayLike

from .errors import DimensionError, ProblemError
from .metrics import vaf

__all__ = [
    "WK_TABLE",
    "wk_response",
    "apply_wk",
    "wk_rms",
    "welch_psd",
    "band_rms",
    "error_psd",
    "default_band",
    "tracking_metrics",
    "TrackingMetrics",
]

#: ISO 2631-1:1997 Table 3, weighting W_k: (one-third-octave centre frequency in Hz, factor).
WK_TABLE = (
    (0.1, 0.0312), (0.125, 0.0486), (0.16, 0.0790), (0.2, 0.121), (0.25, 0.182), (0.315, 0.263),
    (0.4, 0.352), (0.5, 0.418), (0.63, 0.459), (0.8, 0.477), (1.0, 0.482), (1.25, 0.484),
    (1.6, 0.494), (2.0, 0.531), (2.5, 0.631), (3.15, 0.804), (4.0, 0.967), (5.0, 1.039),
    (6.3, 1.054), (8.0, 1.036), (10.0, 0.988), (12.5, 0.902), (16.0, 0.768), (20.0, 0.636),
    (25.0, 0.513), (31.5, 0.405), (40.0, 0.314), (50.0, 0.246), (63.0, 0.186), (80.0, 0.132),
    (100.0, 0.0887), (125.0, 0.0540), (160.0, 0.0285), (200.0, 0.0152), (250.0, 0.00790),
    (315.0, 0.00398), (400.0, 0.00195),
)

# ISO 2631-1 Annex A, Table A.2, row W_k
_WK = {"f1": 0.4, "f2": 100.0, "f3": 12.5, "f4": 12.5, "Q4": 0.63, "f5": 2.37, "Q5": 0.91,
       "f6": 3.35, "Q6": 0.91}


def wk_response(freqs: ArrayLike) -> np.ndarray:
    """Complex analogue response ``W_k(j 2 pi f)`` of the ISO 2631-1 weighting (dimensionless).

    ``H = H_h H_l H_t H_s`` with, for ``p = j 2 pi f`` and ``w_i = 2 pi f_i``:
    ``H_h = 1 / (1 + sqrt2 w1/p + (w1/p)^2)``, ``H_l = 1 / (1 + sqrt2 p/w2 + (p/w2)^2)``,
    ``H_t = (1 + p/w3) / (1 + p/(Q4 w4) + (p/w4)^2)``,
    ``H_s = (1 + p/(Q5 w5) + (p/w5)^2) / (1 + p/(Q6 w6) + (p/w6)^2) (w5/w6)^2``.
    ``W_k(0) = 0`` (the band limit removes the mean).
    """
    f = np.asarray(freqs, dtype=float)
    out = np.zeros(f.shape, dtype=complex)
    nz = f != 0
    p = 2j * math.pi * f[nz]
    w = {k: 2 * math.pi * v for k, v in _WK.items() if k.startswith("f")}
    Hh = 1.0 / (1.0 + math.sqrt(2.0) * w["f1"] / p + (w["f1"] / p) ** 2)
    Hl = 1.0 / (1.0 + math.sqrt(2.0) * p / w["f2"] + (p / w["f2"]) ** 2)
    Ht = (1.0 + p / w["f3"]) / (1.0 + p / (_WK["Q4"] * w["f4"]) + (p / w["f4"]) ** 2)
    Hs = ((1.0 + p / (_WK["Q5"] * w["f5"]) + (p / w["f5"]) ** 2)
          / (1.0 + p / (_WK["Q6"] * w["f6"]) + (p / w["f6"]) ** 2) * (w["f5"] / w["f6"]) ** 2)
    out[nz] = Hh * Hl * Ht * Hs
    return out


def _signals(name, x, *, batch_ok=True):
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim not in ((2, 3) if batch_ok else (2,)):
        raise DimensionError(
            f"{name} has shape {x.shape}, expected (N, channels) or (S, N, channels) (time on the "
            f"axis before the channels)"
        )
    if not np.all(np.isfinite(x)):
        raise DimensionError(f"{name} contains NaN or inf; clean the signal first")
    return x


def _time_contiguous(x):
    """``x`` (..., N, c) with its time axis innermost in memory (a copy unless it is already): reductions and
    transforms over time then run on contiguous data; the logical shape and every value are unchanged."""
    return np.moveaxis(np.ascontiguousarray(np.moveaxis(x, -2, -1)), -1, -2)


def apply_wk(x: ArrayLike, ts: float) -> np.ndarray:
    """The W_k-weighted acceleration of ``x`` (m/s^2), same shape as ``x``.

    ``x`` is ``(N, channels)`` or ``(S, N, channels)``; time is the axis before the channels. The
    record is zero-padded by the settling time of the weighting (:func:`_wk_padding`) before the FFT so
    that the filter's response does not wrap around; the weighting starts from rest like the analogue filter.
    """
    x = _signals("x", x)
    return np.moveaxis(_wk_time_last(np.moveaxis(x, -2, -1), ts), -1, -2)


def _wk_padding(N, ts) -> int:
    """FFT length for the W_k weighting of N samples: the record plus the time in which the weighting's
    slowest analogue pole (the 0.4 Hz Butterworth high pass, decay rate 2 pi f1 / sqrt2 = 1.78 1/s) decays
    by 1e-16, rounded up to a fast FFT size. The circular transform then holds the filter's response
    within the record: changing the padding moves a weighted RMS by ~1e-10 relative (2N and 4N give the
    same figures), while a power of two >= 2N would double the work on long records."""
    w = {k: 2 * math.pi * v for k, v in _WK.items() if k.startswith("f")}
    slowest = min(w["f1"] / math.sqrt(2.0), w["f2"] / math.sqrt(2.0), w["f4"] / (2.0 * _WK["Q4"]),
                  w["f6"] / (2.0 * _WK["Q6"]))
    tail = int(math.ceil(math.log(1e16) / slowest / ts))
    return scipy.fft.next_fast_len(max(16, N + tail), real=True)


def _wk_time_last(xt, ts) -> np.ndarray:
    """:func:`apply_wk` on signals with time on the LAST axis ``(..., N)`` (contiguous transforms)."""
    N = xt.shape[-1]
    nfft = _wk_padding(N, ts)
    buf = np.zeros(xt.shape[:-1] + (nfft,))
    buf[..., :N] = xt  # the one copy: zero padding in place
    X = scipy.fft.rfft(buf, axis=-1, workers=-1, overwrite_x=True)
    X *= wk_response(np.fft.rfftfreq(nfft, ts))
    return scipy.fft.irfft(X, n=nfft, axis=-1, workers=-1, overwrite_x=True)[..., :N]


def wk_rms(x: ArrayLike, ts: float) -> np.ndarray:
    """ISO 2631-1 weighted RMS acceleration ``a_w`` per channel (shape ``x.shape`` without time)."""
    x = _signals("x", x)
    return _wk_rms_time_last(np.moveaxis(x, -2, -1), ts)


def _wk_rms_time_last(xt, ts) -> np.ndarray:
    a = _wk_time_last(xt, ts)
    return np.sqrt(np.einsum("...n,...n->...", a, a) / a.shape[-1])


def default_band(ts: float, *, lo: float = 0.5, hi: float = 50.0) -> tuple[float, float]:
    """Evaluation band a rig engineer would use for road replication: 0.5-50 Hz (ride and comfort
    content of a road target), cut at 80 % of the Nyquist frequency."""
    return (float(lo), float(min(hi, 0.8 * 0.5 / ts)))


def _nperseg(N, ts, band):
    # segments long enough to resolve the band's low edge with >= 4 bins, at most N/4
    want = int(2 ** math.ceil(math.log2(max(16.0, 4.0 / (band[0] * ts)))))
    return int(max(16, min(want, 2 ** int(math.floor(math.log2(max(N // 4, 16)))))))


def _as_batch(x):
    """``(N, c)`` -> ``(1, N, c)``; a batch ``(S, N, c)`` unchanged."""
    return x[None] if x.ndim == 2 else x


_CHUNK = 1 << 22  # segment samples per FFT call (32 MB of float64): bounds the memory of a large batch


def _welch_parts(nper, ts):
    """Hann window (periodic, as scipy.signal.welch), the one-sided density scale per bin, the step."""
    win = scipy.signal.get_window("hann", nper)
    scale = np.full(nper // 2 + 1, 2.0 / ((1.0 / ts) * np.sum(win**2)))
    scale[0] /= 2.0
    if nper % 2 == 0:
        scale[-1] /= 2.0  # the Nyquist bin is not folded
    return win, scale, nper - nper // 2


def _segment_fft(x, win, step, bins):
    """rFFT of the mean-removed, windowed Welch segments of ``x`` ``(B, N, c)``: ``(B, c, nseg, len(bins))``
    (every bin if ``bins`` is None). Linear in ``x``: the segments of ``y = e + r`` transform to the sum."""
    nper = win.size
    seg = np.lib.stride_tricks.sliding_window_view(np.moveaxis(x, -2, -1), nper, axis=-1)[..., ::step, :]
    seg = (seg - seg.mean(axis=-1, keepdims=True)) * win
    F = scipy.fft.rfft(seg, axis=-1)
    return F if bins is None else F[..., bins]


def _check_nperseg(N, nper):
    if not (2 <= nper <= N):
        raise ProblemError(f"Welch segments of {nper} samples do not fit a record of {N} samples; give "
                           f"2 <= nperseg <= {N}")


def _psd_batch(x, ts, nper, bins=None):
    """Welch PSD of ``x`` ``(B, N, c)`` -> ``(B, F, c)``, computed in chunks of runs (bounded memory)."""
    win, scale, step = _welch_parts(nper, ts)
    sc = scale if bins is None else scale[bins]
    B, N, c = x.shape
    nseg = (N - nper) // step + 1
    out = np.empty((B, sc.size, c))
    rows = max(1, _CHUNK // max(1, c * nseg * nper))
    for i in range(0, B, rows):
        F = _segment_fft(x[i : i + rows], win, step, bins)
        out[i : i + rows] = np.moveaxis(np.mean(F.real**2 + F.imag**2, axis=-2) * sc, -1, -2)
    return out


def welch_psd(x: ArrayLike, ts: float, *, band: tuple[float, float] | None = None,
              nperseg: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch PSD (Hann window, 50 % overlap, mean removed per segment, density scaling: the
    estimate of ``scipy.signal.welch`` with those settings, batched over runs): ``(freqs (F,), P)`` with
    ``P`` shaped like ``x`` with the time axis replaced by F (units^2 / Hz).

    Written on ``scipy.fft`` rather than calling ``scipy.signal.welch`` so that a batch of runs is
    transformed in bounded chunks, and so that :func:`error_psd` can form the response's spectrum from the
    error's and the target's segment transforms (the estimate is linear before the squaring) instead of a
    third pass over the batch; tests/test_comfort.py checks it against ``scipy.signal.welch``."""
    x = _signals("x", x)
    band = default_band(ts) if band is None else band
    N = x.shape[x.ndim - 2]
    nper = int(nperseg or _nperseg(N, ts, band))
    _check_nperseg(N, nper)
    P = _psd_batch(_as_batch(x), ts, nper)
    return np.fft.rfftfreq(nper, ts), (P[0] if x.ndim == 2 else P)


def _band_mask(f, band):
    lo, hi = band
    if not (0 <= lo < hi):
        raise ProblemError(f"evaluation band must be [lo, hi] Hz with 0 <= lo < hi; got {band}")
    mask = (f >= lo) & (f <= hi)
    if mask.sum() < 2:
        raise ProblemError(
            f"evaluation band {band} Hz holds {mask.sum()} frequency bins of the PSD; widen it or use "
            f"a longer record"
        )
    return mask


def band_rms(x: ArrayLike, ts: float, *, band: tuple[float, float] | None = None,
             nperseg: int | None = None) -> np.ndarray:
    """RMS of ``x`` within the band: square root of the Welch PSD integrated over the band."""
    band = default_band(ts) if band is None else tuple(band)
    f, P = welch_psd(x, ts, band=band, nperseg=nperseg)
    mask = _band_mask(f, band)
    tax = P.ndim - 2
    df = f[1] - f[0]
    return np.sqrt(np.sum(np.compress(mask, P, axis=tax), axis=tax) * df)


def _spectra(y, r, ts, nper, bins):
    """Welch PSDs of the error ``y - r``, the target and the response, each ``(B, F, c)``: one segment
    transform of the error per run and one of the target (once when it is shared by the batch); the
    response's transform is their sum (the Welch segments are linear in the signal)."""
    win, scale, step = _welch_parts(nper, ts)
    sc = scale if bins is None else scale[bins]
    B, N, c = y.shape
    nseg = (N - nper) // step + 1
    shared = r.shape[0] == 1 and B > 1
    Fr_shared = _segment_fft(r, win, step, bins) if shared else None
    Pe, Pr, Py = (np.empty((B, sc.size, c)) for _ in range(3))
    rows = max(1, _CHUNK // max(1, c * nseg * nper))

    def psd(F):
        return np.moveaxis(np.mean(F.real**2 + F.imag**2, axis=-2) * sc, -1, -2)

    for i in range(0, B, rows):
        rr = r if shared else r[i : i + rows]
        Fe = _segment_fft(y[i : i + rows] - rr, win, step, bins)
        Fr = Fr_shared if shared else _segment_fft(rr, win, step, bins)
        Pe[i : i + rows] = psd(Fe)
        Pr[i : i + rows] = psd(Fr)
        Py[i : i + rows] = psd(Fe + Fr)
    return Pe, Pr, Py


#: the floor of ``psd_error_db`` (an error of 1e-15 of the target's RMS: round-off, a perfect match)
PSD_ERROR_DB_FLOOR = -300.0


def _band_figures(Pe, Pr, Py, df):
    """Band RMS of the error and the target, and the error's band power over the target's in dB, over the band
    bins the PSDs ``(B, F_band, c)`` hold.

    The dB figure is ``10 log10(sum Pe / sum Pr)`` = ``20 log10(relative band error)``: the error PSD relative
    to the target PSD, integrated over the band, so a smaller error always reads lower (0 dB: the error is as
    large as the target). It replaces the mean over the band's bins of ``|10 log10(P_response / P_target)|``,
    which the bins where the target has almost no power dominate (a loop of VAF 99.9 % read 1.2 dB, the
    feed-forward of VAF 85 % 2.9 dB on the four-poster) and which is blind to phase."""
    e_b = np.sqrt(np.sum(Pe, axis=1) * df)
    r_b = np.sqrt(np.sum(Pr, axis=1) * df)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(r_b > 0, e_b / np.where(r_b > 0, r_b, 1.0), np.inf)
        db = np.maximum(20.0 * np.log10(rel), PSD_ERROR_DB_FLOOR)
    return e_b, rel, db


def _pair_batch(y, r):
    """``y`` and ``r`` as batches ``(B, N, c)`` (``r`` with B = 1 when one target is shared by a batch)."""
    shared = r.ndim == 2 and y.ndim == 3  # one target for a batch: its spectrum is computed once
    if (y.shape[1:] if shared else y.shape) != r.shape:
        raise DimensionError(f"y has shape {y.shape} but r has shape {r.shape}; they must match")
    return _as_batch(y), _as_batch(r)


def error_psd(y: ArrayLike, r: ArrayLike, ts: float, *, band: tuple[float, float] | None = None,
              nperseg: int | None = None) -> dict:
    """Error spectra on the evaluation band (docs/methods.md §6, step 5).

    Returns
    -------
    dict with ``freqs`` (F,), ``P_error`` / ``P_target`` / ``P_response`` (PSDs, shaped like the
    signals with time replaced by F), ``band`` and, per channel, ``band_rms_error`` (RMS of the error in
    the band), ``relative_band_error`` (that over the target's band RMS) and ``psd_error_db`` (the error's
    PSD relative to the target's over the band, ``10 log10(band power of y - r / band power of r)`` dB: 0 dB =
    an error as large as the target, lower is better; floored at :data:`PSD_ERROR_DB_FLOOR`).
    """
    y = _signals("y", y)
    r = _signals("r", r)
    yb, rb = _pair_batch(y, r)
    band = default_band(ts) if band is None else tuple(band)
    N = y.shape[y.ndim - 2]
    nper = int(nperseg or _nperseg(N, ts, band))
    _check_nperseg(N, nper)
    f = np.fft.rfftfreq(nper, ts)
    mask = _band_mask(f, band)
    Pe, Pr, Py = _spectra(yb, rb, ts, nper, None)
    e_b, rel, db = _band_figures(Pe[:, mask], Pr[:, mask], Py[:, mask], f[1] - f[0])
    one = (lambda a: a[0]) if y.ndim == 2 else (lambda a: a)  # noqa: E731
    return {"freqs": f, "P_error": one(Pe), "P_target": one(Pr), "P_response": one(Py), "band": band,
            "band_rms_error": one(e_b), "relative_band_error": one(rel), "psd_error_db": one(db)}


@dataclass(frozen=True)
class TrackingMetrics:
    """Per-output and drive metrics of one run or a batch (leading sample axis ``S`` for a batch).

    Output metrics have shape ``(p,)`` (or ``(S, p)``); drive metrics ``(m,)`` (or ``(S, m)``).
    ``wk_rms_target`` / ``wk_rms_response`` are NaN for outputs that are not accelerations.
    """

    vaf: np.ndarray
    rms_error: np.ndarray
    peak_error: np.ndarray
    relative_rms_error: np.ndarray
    band_rms_error: np.ndarray
    relative_band_error: np.ndarray
    psd_error_db: np.ndarray
    wk_rms_target: np.ndarray
    wk_rms_response: np.ndarray
    drive_rms: np.ndarray
    drive_peak: np.ndarray
    drive_stroke: np.ndarray
    drive_velocity_rms: np.ndarray
    drive_velocity_peak: np.ndarray
    band: tuple

    def as_dict(self) -> dict:
        """JSON-able: every array as nested lists."""
        return {k: (np.asarray(v).tolist() if not isinstance(v, tuple) else list(v))
                for k, v in self.__dict__.items()}


def tracking_metrics(y: ArrayLike, r: ArrayLike, u: ArrayLike, ts: float, *, band: tuple[float, float] | None = None,
                     wk_channels: Sequence[int] = (), nperseg: int | None = None) -> TrackingMetrics:
    """All tracking and drive metrics of one run or a batch.

    Parameters
    ----------
    y : (N, p) or (S, N, p) response (what the rig's sensors are judged on)
    r : (N, p) or (S, N, p) target
    u : (N, m) or (S, N, m) applied drive
    ts : float, sampling time in s
    band : (lo, hi) evaluation band in Hz (default :func:`default_band`)
    wk_channels : indices of outputs that are accelerations in m/s^2 (W_k applies to those only)
    """
    # time-contiguous memory (the logical shape stays (..., N, channels)): every figure below reduces over time
    y = _time_contiguous(_signals("y", y))
    r0 = r = _time_contiguous(_signals("r", r))
    u = _time_contiguous(_signals("u", u))
    shared = r.ndim == 2 and y.ndim == 3  # one target for the whole batch: its own figures once
    if shared:
        r = np.broadcast_to(r, y.shape)
    if y.shape != r.shape:
        raise DimensionError(f"y has shape {y.shape} but r has shape {r.shape}; they must match")
    if u.shape[:-1] != y.shape[:-1]:
        raise DimensionError(f"u has shape {u.shape}, expected {y.shape[:-1] + (None,)} like y")
    band = default_band(ts) if band is None else tuple(float(b) for b in band)
    tax = y.ndim - 2
    e = y - r
    rms = lambda x: np.sqrt(np.einsum("...nc,...nc->...c", x, x) / x.shape[tax])  # noqa: E731
    rms_e = rms(e)
    rms_r = np.sqrt(np.mean(r0**2, axis=r0.ndim - 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(rms_r > 0, rms_e / np.where(rms_r > 0, rms_r, 1.0), np.inf)
    N = y.shape[tax]
    nper = int(nperseg or _nperseg(N, ts, band))
    _check_nperseg(N, nper)
    f = np.fft.rfftfreq(nper, ts)
    bins = np.flatnonzero(_band_mask(f, band))  # only the band's bins are transformed into figures
    yb, rb = _pair_batch(y, r0)
    e_b, rel_b, db = _band_figures(*_spectra(yb, rb, ts, nper, bins), f[1] - f[0])
    one = (lambda a: a[0]) if y.ndim == 2 else (lambda a: a)  # noqa: E731
    spec = {"band_rms_error": one(e_b), "relative_band_error": one(rel_b), "psd_error_db": one(db)}
    wk_t = np.full(rms_e.shape, np.nan)
    wk_y = np.full(rms_e.shape, np.nan)
    ch = [int(c) for c in wk_channels]
    if ch:
        # time-last views of the time-contiguous signals: the channels' rows are contiguous, no transposes
        wk_t[..., ch] = _wk_rms_time_last(np.moveaxis(r0, -2, -1)[..., ch, :], ts)
        wk_y[..., ch] = _wk_rms_time_last(np.moveaxis(y, -2, -1)[..., ch, :], ts)
    du = np.diff(u, axis=tax) / ts
    return TrackingMetrics(
        vaf=vaf(y, r), rms_error=rms_e, peak_error=np.max(np.abs(e), axis=tax),
        relative_rms_error=rel, band_rms_error=spec["band_rms_error"],
        relative_band_error=spec["relative_band_error"], psd_error_db=spec["psd_error_db"],
        wk_rms_target=wk_t, wk_rms_response=wk_y,
        drive_rms=rms(u), drive_peak=np.max(np.abs(u), axis=tax),
        drive_stroke=np.max(u, axis=tax) - np.min(u, axis=tax),
        drive_velocity_rms=np.sqrt(np.mean(du**2, axis=tax)), drive_velocity_peak=np.max(np.abs(du), axis=tax),
        band=band,
    )
