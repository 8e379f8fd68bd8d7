"""Leaf module: tracking metrics on signals shaped (time, channels).

:func:`vaf` is the package's only implementation of the paper's VAF: every stage that reports one (the
pipeline's tracking metrics, :mod:`studio.comfort` for runs and batches, the drive-file iteration of
:mod:`studio.twr`, identification fit and validation in :mod:`studio.identify`) calls it, so they share
one zero-variance rule.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .errors import DimensionError

__all__ = ["vaf", "vaf_from_variances", "rms", "peak", "rms_error"]


def _pair(y, r):
    y = np.asarray(y, float)
    r = np.asarray(r, float)
    if y.ndim == 1:
        y = y[:, None]
    if r.ndim == 1:
        r = r[:, None]
    if y.shape != r.shape:
        raise DimensionError(f"y has shape {y.shape} but r has shape {r.shape}; they must match (time, channels)")
    return y, r


def vaf(y: ArrayLike, r: ArrayLike) -> np.ndarray:
    """Variance accounted for per channel, in percent: the paper's definition (docs/paper.md, under Table "VAF")

        ``VAF(y, r) = (1 - var(y - r) / var(y)) * 100``

    with ``y`` the response being judged (the rig's or the system's output, or the measured output when a
    model's prediction ``r`` is validated against it) and ``r`` the signal it should reproduce. VAF is
    not symmetric: the variance of ``y`` is the denominator. Offsets do not count (variances only).

    Parameters
    ----------
    y : array_like, shape (N, p) or (S, N, p)
        Response, time on the axis before the channels; a batch of S runs on a leading axis. A 1-D
        array is one channel, (N,) -> (N, 1).
    r : array_like, shape like ``y``, or (N, p) shared by a batch ``y`` (S, N, p)

    Returns
    -------
    ndarray, shape (p,) or (S, p)
        Percent; 100 is a perfect match, any value below 0 is possible (the error varies more than ``y``).

    Notes
    -----
    Zero variance of ``y`` (a constant response): 100 if ``var(y - r) = 0`` as well (``r`` equals ``y`` up
    to an offset, which VAF ignores everywhere else too), ``-inf`` otherwise (the limit of the formula as
    ``var(y) -> 0`` with a varying error). No warning is emitted in either case.

    Raises
    ------
    DimensionError
        ``y`` not 1-, 2- or 3-D, or ``r`` neither shaped like ``y`` nor like one run of the batch ``y``.
    """
    y = np.asarray(y, float)
    r = np.asarray(r, float)
    if y.ndim == 1:
        y = y[:, None]
    if r.ndim == 1:
        r = r[:, None]
    if y.ndim not in (2, 3) or not (r.shape == y.shape or (y.ndim == 3 and r.shape == y.shape[1:])):
        raise DimensionError(
            f"y has shape {y.shape} but r has shape {r.shape}; expected y (N, channels) or (S, N, channels) "
            f"and r of the same shape (or (N, channels) shared by every run of a batch y)"
        )
    return vaf_from_variances(np.var(y, axis=-2), np.var(y - r, axis=-2))


def vaf_from_variances(var_y: ArrayLike, var_e: ArrayLike) -> np.ndarray:
    """:func:`vaf` from the variances of the response ``var(y)`` and of the error ``var(y - r)`` (per channel,
    any shape): the one place of the formula and its zero-variance rule, for callers that have the variances
    already (the batch statistics of :func:`studio.kernels.run_statistics`)."""
    vy = np.asarray(var_y, dtype=float)
    ve = np.asarray(var_e, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(vy > 0, (1.0 - ve / np.where(vy > 0, vy, 1.0)) * 100.0,
                        np.where(ve == 0, 100.0, -np.inf))


def rms(x: ArrayLike) -> np.ndarray:
    """Root mean square per channel."""
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    return np.sqrt(np.mean(x**2, axis=0))


def peak(x: ArrayLike) -> np.ndarray:
    """Largest absolute value per channel."""
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    return np.max(np.abs(x), axis=0)


def rms_error(y: ArrayLike, r: ArrayLike) -> np.ndarray:
    """RMS of ``y - r`` per channel."""
    y, r = _pair(y, r)
    return rms(y - r)
