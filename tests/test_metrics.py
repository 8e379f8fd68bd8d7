"""The package's one VAF (studio.metrics.vaf): definition, batches, the zero-variance rule, and its callers."""

from __future__ import annotations

import statistics

import numpy as np
import pytest

from studio import metrics
from studio.comfort import tracking_metrics
from studio.errors import DimensionError


def _vaf_by_hand(y, r):
    """paper.md: (1 - var(y - r) / var(y)) * 100, one channel at a time with the statistics module."""
    return np.array([(1.0 - statistics.pvariance(y[:, j] - r[:, j]) / statistics.pvariance(y[:, j])) * 100.0
                     for j in range(y.shape[1])])


def test_vaf_analytic_sines():
    """y = a sin, r = b sin over whole periods: var(y - r) / var(y) = (1 - b/a)^2 exactly."""
    k = np.arange(4000)
    s = np.sin(2 * np.pi * k / 100)
    a, b = np.array([2.0, 1.0, 3.0]), np.array([1.5, 1.0, -3.0])
    y, r = s[:, None] * a, s[:, None] * b + np.array([5.0, -1.0, 0.0])  # offsets do not count
    np.testing.assert_allclose(metrics.vaf(y, r), (1 - (1 - b / a) ** 2) * 100, rtol=1e-12, atol=1e-10)


def test_vaf_against_statistics_and_not_symmetric():
    rng = np.random.default_rng(0)
    r = np.cumsum(rng.standard_normal((500, 2)), axis=0)
    y = r + 0.3 * rng.standard_normal((500, 2))
    np.testing.assert_allclose(metrics.vaf(y, r), _vaf_by_hand(y, r), rtol=1e-12)
    # var(y) is the denominator: y = 2 r gives 1 - 1/4 one way and 1 - 1/1 the other
    np.testing.assert_allclose(metrics.vaf(2 * r, r), [75.0, 75.0], rtol=1e-12)
    np.testing.assert_allclose(metrics.vaf(r, 2 * r), [0.0, 0.0], atol=1e-10)
    np.testing.assert_allclose(metrics.vaf(y[:, 0], r[:, 0]), metrics.vaf(y[:, :1], r[:, :1]), rtol=0)


def test_vaf_batch_equals_runs_and_shared_reference():
    rng = np.random.default_rng(1)
    r = rng.standard_normal((300, 2))
    Y = r + rng.standard_normal((4, 300, 2)) * np.array([0.1, 0.2, 0.4, 0.8])[:, None, None]
    per_run = np.array([_vaf_by_hand(Y[s], r) for s in range(4)])
    np.testing.assert_allclose(metrics.vaf(Y, r), per_run, rtol=1e-12)
    np.testing.assert_allclose(metrics.vaf(Y, np.broadcast_to(r, Y.shape)), per_run, rtol=1e-12)
    assert np.all(np.diff(metrics.vaf(Y, r), axis=0) < 0)


def test_vaf_zero_variance_rule():
    """Constant response: 100 if the error is constant too (r = y + offset), -inf otherwise; no warning."""
    N = 200
    y = np.column_stack([np.full(N, 2.0), np.full(N, 2.0), np.sin(np.arange(N))])
    r = np.column_stack([np.full(N, -1.0), np.cos(np.arange(N)), np.sin(np.arange(N))])
    out = metrics.vaf(y, r)
    assert out[0] == 100.0 and out[1] == -np.inf and out[2] == 100.0
    batch = metrics.vaf(np.stack([y, y]), r)
    np.testing.assert_array_equal(batch, np.stack([out, out]))
    # the batch metrics of comfort follow the same rule (they call the same function)
    u = np.zeros((N, 1))
    np.testing.assert_array_equal(tracking_metrics(y, r, u, 0.01).vaf, out)


@pytest.mark.parametrize("y_shape, r_shape", [((10, 2), (10, 3)), ((10, 2), (9, 2)), ((3, 10, 2), (2, 10, 2)),
                                              ((10, 2), (3, 10, 2)), ((2, 3, 10, 2), (2, 3, 10, 2))])
def test_vaf_shape_errors(y_shape, r_shape):
    with pytest.raises(DimensionError, match="y has shape"):
        metrics.vaf(np.ones(y_shape), np.ones(r_shape))
