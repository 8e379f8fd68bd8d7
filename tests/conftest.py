"""Shared fixtures: the paper's quarter car (model and system), sampled at Ts = 5 ms."""

import os
import tempfile
from pathlib import Path

# property-based tests keep their example database in a temporary folder, not in the checkout
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", tempfile.mkdtemp(prefix="studio-hypothesis-"))

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
MODEL = dict(m_c=200.0, m_w=33.0, c_c=9000.0, c_w=20000.0, d_c=1200.0)
SYSTEM = dict(m_c=300.0, m_w=30.0, c_c=7000.0, c_w=22000.0, d_c=1100.0)
TS = 0.005


@pytest.fixture(scope="session")
def quarter_car_plants():
    from studio.discretize import discretize
    from studio.plant import quarter_car

    sp = quarter_car()
    return discretize(sp, MODEL, TS), discretize(sp, SYSTEM, TS)


def random_system_with_zeros(rng, *, n, m, p, zeros, scale=0.5):
    """A random discrete (A, B, C) with the given invariant zeros, built in canonical form and hidden
    by a random similarity (methods.md §1.1, check [V])."""
    r = len(zeros)
    Z = np.diag(zeros) if r else np.zeros((0, 0))
    A = rng.standard_normal((n, n)) * scale
    A[:r, :r] = Z
    A[r : n - m, :r] = 0.0  # A21 = A31 = 0
    # the (x1, y1) part must make (A111, A121) observable beyond the zeros block: random is generic
    B = np.zeros((n, m))
    B[n - m :, :] = rng.standard_normal((m, m)) + 2 * np.eye(m)
    Tq, _ = np.linalg.qr(rng.standard_normal((p, p)))
    C = np.hstack([np.zeros((p, n - p)), Tq])
    Tsim = rng.standard_normal((n, n)) + n * np.eye(n)
    Ti = np.linalg.inv(Tsim)
    return Tsim @ A @ Ti, Tsim @ B, C @ Ti
