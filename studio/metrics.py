"""Leaf module: tracking metrics on signals shaped (time, channels)."""

from __future__ import annotations

import numpy as np

from .errors import DimensionError

__all__ = ["vaf", "rms", "peak", "rms_error"]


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


def vaf(y, r) -> np.ndarray:
    """Variance accounted for per channel, in percent, the paper's definition:
    ``VAF(y, r) = (1 - var(y - r) / var(y)) * 100`` (paper.md, under Table "VAF")."""
    y, r = _pair(y, r)
    vy = np.var(y, axis=0)
    ve = np.var(y - r, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(vy > 0, (1.0 - ve / np.where(vy > 0, vy, 1.0)) * 100.0, np.where(ve == 0, 100.0, -np.inf))
    return out


def rms(x) -> np.ndarray:
    """Root mean square per channel."""
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    return np.sqrt(np.mean(x**2, axis=0))


def peak(x) -> np.ndarray:
    """Largest absolute value per channel."""
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    return np.max(np.abs(x), axis=0)


def rms_error(y, r) -> np.ndarray:
    """RMS of ``y - r`` per channel."""
    y, r = _pair(y, r)
    return rms(y - r)
