"""Frequency-response estimation from records: the H1 estimator with Welch averaging (docs/methods.md §6, step 1).

The rig is driven with broadband noise ``u`` (m channels) and the responses ``y`` (p channels) are recorded,
both sampled every ``ts`` seconds. Splitting the record into overlapping windowed segments and averaging
their periodograms (Welch) gives the auto- and cross-spectral matrices

    S_uu(f) = mean_k U_k(f) U_k(f)^H   (m, m),     S_yu(f) = mean_k Y_k(f) U_k(f)^H   (p, m),

and the H1 estimate ``H(f) = S_yu(f) S_uu(f)^{-1}`` (p, m), which is unbiased for noise on the outputs.
The multiple coherence of output i,

    gamma_i^2(f) = S_yu,i(f) S_uu(f)^{-1} S_yu,i(f)^H / S_yy,ii(f)     in [0, 1],

is the fraction of the output power explained linearly by all inputs together; it is 1 for a noise-free
linear system (up to leakage) and drops where sensor noise or nonlinearity dominates.

:func:`frf_of_model` gives the exact FRF ``C (z I - A)^{-1} B + D`` of a discrete-time state-space model
on the unit circle ``z = exp(j 2 pi f ts)``, the reference against which estimates and identified models
are compared (used by :mod:`studio.identify` and by the drive-file iteration baseline).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import signal as _signal

from studio.discretize import readonly
from studio.errors import DimensionError, TargetError, check_shape

__all__ = ["FRF", "estimate_frf", "frf_of_model"]

#: Relative reciprocal condition below which S_uu(f) counts as singular (inputs linearly dependent).
_RCOND = 1e-10


@dataclass(frozen=True)
class FRF:
    """An estimated (or evaluated) frequency response.

    Attributes
    ----------
    freqs : ndarray, shape (F,)
        Frequencies in Hz, from 0 to the Nyquist frequency ``1 / (2 ts)``.
    H : ndarray, shape (F, p, m), complex
        H1 estimate ``S_yu S_uu^{-1}`` (output i, input j at ``H[:, i, j]``).
    coherence : ndarray, shape (F, p)
        Multiple coherence of each output with all inputs, in [0, 1].
    ts : float
        Sampling time of the record in seconds.
    """

    freqs: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    ts: float

    def __post_init__(self):
        object.__setattr__(self, "freqs", readonly(self.freqs, float))
        object.__setattr__(self, "H", readonly(self.H, complex))
        object.__setattr__(self, "coherence", readonly(self.coherence, float))
        object.__setattr__(self, "ts", float(self.ts))
        F = self.freqs.shape[0] if self.freqs.ndim == 1 else None
        check_shape("FRF.freqs", self.freqs, (None,))
        check_shape("FRF.H", self.H, (F, None, None))
        check_shape("FRF.coherence", self.coherence, (F, self.H.shape[1]))

    @property
    def p(self) -> int:
        """Number of outputs."""
        return self.H.shape[1]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.H.shape[2]


def as_record(name: str, x: ArrayLike) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 2:
        raise DimensionError(
            f"{name} has shape {x.shape}, expected (N, channels) with time along axis 0; "
            f"for a single channel pass {name}.reshape(-1, 1)"
        )
    if not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x):
        raise TargetError(f"{name} must hold real numbers, got dtype {x.dtype}; convert it to float")
    x = x.astype(float)
    if not np.all(np.isfinite(x)):
        bad = np.argwhere(~np.isfinite(x))[0]
        raise TargetError(
            f"{name} contains NaN or inf (first at sample {bad[0]}, channel {bad[1]}); expected finite "
            f"samples; remove or interpolate the missing samples"
        )
    return x


def _default_nperseg(N):
    # about 16 segments at 50 % overlap, a power of two, between 16 and 4096 samples
    k = int(np.floor(np.log2(max(N / 8.0, 16.0))))
    return int(min(max(2**k, 16), 4096, N))


def estimate_frf(u: ArrayLike, y: ArrayLike, *, ts: float, nperseg: int | None = None, window: str = "hann",
                 overlap: float = 0.5, detrend: bool = True) -> FRF:
    """H1 frequency-response estimate with Welch averaging and multiple coherence (docs/methods.md §6, step 1).

    Parameters
    ----------
    u : array_like, shape (N, m)
        Input record (drive), time along axis 0.
    y : array_like, shape (N, p)
        Output record (responses), same length and sampling as ``u``.
    ts : float
        Sampling time in seconds (> 0).
    nperseg : int, optional
        Segment length in samples. Default: a power of two giving about 16 segments (at most 4096).
        Longer segments resolve lightly damped modes better; more segments lower the variance.
    window : str or tuple or array_like, optional
        Taper applied to each segment, anything :func:`scipy.signal.get_window` accepts, or an array of
        length ``nperseg``. Default ``"hann"``.
    overlap : float, optional
        Fraction of ``nperseg`` by which consecutive segments overlap, ``0 <= overlap < 1``. Default 0.5.
    detrend : bool, optional
        Remove the mean of the whole record from each channel first (default True; sensor offsets).
        The mean is removed once, not per segment as :func:`scipy.signal.welch` does, because per-segment
        removal biases the low-frequency bins of H1 (measured: 0.8 % of peak |H| at f = 0 for 1024-sample
        segments, against 0.06 % without it).

    Returns
    -------
    FRF
        ``freqs`` (F,) with ``F = nperseg // 2 + 1``, ``H`` (F, p, m), ``coherence`` (F, p), ``ts``.

    Raises
    ------
    DimensionError
        ``u`` or ``y`` not two-dimensional, or different lengths.
    TargetError
        NaN/inf samples, non-positive ``ts``, a record shorter than one segment, a bad ``overlap`` or
        ``window``, or inputs that are linearly dependent (S_uu singular at every frequency).
    """
    u = as_record("u", u)
    y = as_record("y", y)
    if u.shape[0] != y.shape[0]:
        raise DimensionError(
            f"u has {u.shape[0]} samples but y has {y.shape[0]}; expected records of equal length "
            f"sampled together; trim both to the same time span"
        )
    N, m = u.shape
    p = y.shape[1]
    if m == 0 or p == 0:
        raise DimensionError(f"u has {m} channels and y has {p}; expected at least one of each")
    try:
        ts = float(ts)
    except (TypeError, ValueError):
        raise TargetError(f"ts must be a number of seconds, got {ts!r}") from None
    if not np.isfinite(ts) or ts <= 0:
        raise TargetError(f"ts must be a positive sampling time in seconds, got {ts}")
    if nperseg is None:
        nperseg = _default_nperseg(N)
    if isinstance(nperseg, bool) or not isinstance(nperseg, (int, np.integer)) or nperseg < 4:
        raise TargetError(f"nperseg must be an integer >= 4 samples, got {nperseg!r}")
    nperseg = int(nperseg)
    if nperseg > N:
        raise TargetError(
            f"the record has {N} samples, fewer than one segment of nperseg={nperseg}; "
            f"record longer or pass a smaller nperseg"
        )
    if not (0.0 <= float(overlap) < 1.0):
        raise TargetError(f"overlap must satisfy 0 <= overlap < 1 (a fraction of nperseg), got {overlap}")
    if isinstance(window, (str, tuple)):
        try:
            win = _signal.get_window(window, nperseg)
        except ValueError as exc:
            raise TargetError(f"unknown window {window!r} ({exc}); use e.g. 'hann' or 'boxcar'") from None
    else:
        win = np.asarray(window, dtype=float)
        if win.shape != (nperseg,):
            raise DimensionError(
                f"window has shape {win.shape}, expected ({nperseg},) = (nperseg,); pass a window of "
                f"nperseg samples or a window name"
            )
    step = max(1, int(round(nperseg * (1.0 - float(overlap)))))
    starts = np.arange(0, N - nperseg + 1, step)

    if detrend:
        u = u - u.mean(axis=0)
        y = y - y.mean(axis=0)
    # segments: (K, nperseg, channels)
    idx = starts[:, None] + np.arange(nperseg)[None, :]
    us = u[idx]
    ys = y[idx]
    U = np.fft.rfft(us * win[None, :, None], axis=1)  # (K, F, m)
    Y = np.fft.rfft(ys * win[None, :, None], axis=1)  # (K, F, p)
    K = len(starts)
    Suu = np.einsum("kfi,kfj->fij", U, U.conj()) / K  # (F, m, m)
    Syu = np.einsum("kfi,kfj->fij", Y, U.conj()) / K  # (F, p, m)
    Syy = np.einsum("kfi,kfi->fi", Y, Y.conj()).real / K  # (F, p)
    freqs = np.fft.rfftfreq(nperseg, d=ts)

    # H = Syu Suu^{-1} via the pseudo-inverse of the Hermitian Suu: exact where Suu is regular, and
    # finite (least-norm) at frequencies where the inputs carry no independent power.
    sv = np.linalg.svd(Suu, compute_uv=False)  # (F, m), descending
    scale = np.max(sv[:, 0]) if sv.size else 0.0
    if scale == 0.0:
        raise TargetError("the input record u is constant (no excitation); drive the rig with broadband noise")
    regular = sv[:, -1] > _RCOND * np.maximum(sv[:, 0], _RCOND * scale)
    if not np.any(regular):
        raise TargetError(
            f"the {m} input channels are linearly dependent at every frequency (S_uu is singular), so "
            f"H1 = S_yu S_uu^-1 is undefined; expected independent excitation of each input; drive the "
            f"inputs with uncorrelated noise"
        )
    Suu_pinv = np.linalg.pinv(Suu, rcond=_RCOND, hermitian=True)
    H = Syu @ Suu_pinv
    explained = np.einsum("fij,fjk,fik->fi", Syu, Suu_pinv, Syu.conj()).real
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = np.where(Syy > 0, explained / np.where(Syy > 0, Syy, 1.0), 0.0)
    coh = np.clip(coh, 0.0, 1.0)
    return FRF(freqs=freqs, H=H, coherence=coh, ts=ts)


def frf_of_model(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None, *, ts: float,
                 freqs: ArrayLike) -> np.ndarray:
    """Exact frequency response of a discrete-time state-space model.

    ``H(f) = C (z I - A)^{-1} B + D`` with ``z = exp(j 2 pi f ts)`` for the model
    ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` (docs/paper.md (1) has ``D = 0``).

    Parameters
    ----------
    A, B, C : array_like, shapes (n, n), (n, m), (p, n)
    D : array_like, shape (p, m), or None for zero
    ts : float
        Sampling time in seconds (> 0).
    freqs : array_like, shape (F,)
        Frequencies in Hz.

    Returns
    -------
    ndarray, shape (F, p, m), complex
    """
    A = np.asarray(A, dtype=float)
    check_shape("A", A, (None, None))
    n = A.shape[0]
    check_shape("A", A, (n, n))
    B = np.asarray(B, dtype=float)
    check_shape("B", B, (n, None))
    m = B.shape[1]
    C = np.asarray(C, dtype=float)
    check_shape("C", C, (None, n))
    p = C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float)
    check_shape("D", D, (p, m))
    freqs = np.asarray(freqs, dtype=float)
    check_shape("freqs", freqs, (None,))
    ts = float(ts)
    if not np.isfinite(ts) or ts <= 0:
        raise TargetError(f"ts must be a positive sampling time in seconds, got {ts}")
    z = np.exp(2j * np.pi * freqs * ts)
    if n == 0:
        return np.broadcast_to(D.astype(complex), (len(freqs), p, m)).copy()
    # eigen-decomposition route is faster but loses accuracy for defective A; batched solves are robust
    M = z[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (len(freqs), n, m)))
    return C[None] @ X + D[None]
