"""The one single-system simulator (studio.lti): lsim against scipy.signal.dlsim and against the recursion
written out, on both paths of the blocked recursion (short runs step by step, long runs by blocks)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from studio.errors import DimensionError, TargetError
from studio.lti import lsim, run_recursion

RTOL = 1e-12


def recursion(A, B, C, D, u, x0):
    """x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k], one step at a time."""
    x = np.array(x0, dtype=float)
    X, Y = [], []
    for k in range(u.shape[0]):
        X.append(x)
        Y.append(C @ x + D @ u[k])
        x = A @ x + B @ u[k]
    return np.array(Y).reshape(u.shape[0], C.shape[0]), np.array(X).reshape(u.shape[0], A.shape[0])


def random_system(n, m, p, rng, radius):
    """Random real (A, B, C, D) with spectral radius ``radius`` (a complex pair on it when n > 1), similar to
    a normal matrix by a transformation of condition number <= 4: rounding is then not amplified by
    transient growth of ``A^k``, in the loop, in dlsim or in the blocks."""
    lam = rng.uniform(0.2, radius, n)
    A = np.diag(lam)
    if n > 1:
        th = rng.uniform(0.1, 1.5)
        A[:2, :2] = radius * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    T = np.linalg.qr(rng.standard_normal((n, n)))[0] * rng.uniform(0.5, 2.0, n)
    A = np.linalg.solve(T, A @ T)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))


def rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


# (n, m, p, N, spectral radius): short runs (plain loop, N <= 256), the boundary, long runs by blocks
# (N not a multiple of the block), and a lightly damped mode at radius 0.9995 (the identified quarter car:
# 0.9945).
CASES = [(1, 1, 1, 50, 0.9), (4, 1, 2, 256, 0.95), (4, 1, 2, 257, 0.95), (5, 2, 3, 3001, 0.97),
         (8, 3, 5, 1000, 0.99), (4, 1, 2, 20000, 0.9995)]


@pytest.mark.parametrize("n, m, p, N, radius", CASES)
def test_lsim_matches_dlsim_and_the_recursion(n, m, p, N, radius):
    rng = np.random.default_rng(n * 1000 + N)
    A, B, C, D = random_system(n, m, p, rng, radius)
    u = rng.standard_normal((N, m))
    x0 = rng.standard_normal(n)
    y, x = lsim(A, B, C, D, u, x0=x0)
    assert y.shape == (N, p) and x.shape == (N, n)
    y_ref, x_ref = recursion(A, B, C, D, u, x0)
    assert rel(y, y_ref) < RTOL and rel(x, x_ref) < RTOL
    _, y_sp, x_sp = scipy.signal.dlsim((A, B, C, D, 1.0), u, x0=x0)
    assert rel(y, y_sp) < RTOL and rel(x, x_sp) < RTOL


def test_marginally_stable_double_integrator_and_zero_state():
    """Eigenvalue 1 twice (a Jordan block): the state grows linearly, the blocks must not lose digits."""
    ts = 0.01
    A = np.array([[1.0, ts], [0.0, 1.0]])
    B = np.array([[0.5 * ts**2], [ts]])
    C = np.array([[1.0, 0.0]])
    u = np.ones((5000, 1))
    y, x = lsim(A, B, C, None, u)
    k = np.arange(5000)
    np.testing.assert_allclose(x[:, 1], k * ts, rtol=RTOL, atol=1e-13)  # velocity of a unit push
    np.testing.assert_allclose(y[:, 0], 0.5 * (k * ts) ** 2, rtol=RTOL, atol=1e-13)  # exact ZOH position
    assert rel(y, recursion(A, B, C, np.zeros((1, 1)), u, np.zeros(2))[0]) < RTOL


def test_static_gain_and_empty_run():
    rng = np.random.default_rng(3)
    D = rng.standard_normal((2, 3))
    u = rng.standard_normal((40, 3))
    y, x = lsim(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((2, 0)), D, u)
    np.testing.assert_allclose(y, u @ D.T, rtol=RTOL)
    assert x.shape == (40, 0)
    A, B, C, D = random_system(3, 1, 1, rng, 0.5)
    y, x = lsim(A, B, C, D, np.zeros((0, 1)))
    assert y.shape == (0, 1) and x.shape == (0, 3)


@pytest.mark.parametrize("block", [1, 7, 128, 500])
def test_run_recursion_blocks_agree_with_the_loop(block):
    """Any block length gives the loop's states, the last one (after the final input) included."""
    rng = np.random.default_rng(4)
    F, G, _, _ = random_system(6, 2, 1, rng, 0.98)
    w = rng.standard_normal((1537, 2))
    s0 = rng.standard_normal(6)
    S = run_recursion(F, G, w, s0, block=block)
    ref = [s0]
    for k in range(w.shape[0]):
        ref.append(F @ ref[-1] + G @ w[k])
    assert S.shape == (1538, 6) and rel(S, np.array(ref)) < RTOL


@pytest.mark.parametrize(
    "args, exc, match",
    [
        (dict(u=np.zeros(10)), DimensionError, r"reshape\(-1, 1\)"),
        (dict(u=np.zeros((10, 2))), DimensionError, r"u has shape \(10, 2\), expected \(N, 1\)"),
        (dict(B=np.zeros((3, 1))), DimensionError, "B has shape"),
        (dict(D=np.zeros((1, 1))), DimensionError, "D has shape"),
        (dict(x0=np.zeros(3)), DimensionError, "x0 has shape"),
        (dict(u=np.array([[0.0], [np.nan]])), TargetError, r"u contains NaN or inf \(first at index \(1, 0\)\)"),
        (dict(x0=np.array([0.0, np.inf])), TargetError, r"x0 contains NaN or inf \(first at index \(1,\)\)"),
    ],
    ids=["u 1-D", "u columns", "B rows", "D shape", "x0 size", "NaN input", "inf state"],
)
def test_bad_input(args, exc, match):
    kw = dict(A=0.5 * np.eye(2), B=np.ones((2, 1)), C=np.ones((2, 2)), D=np.zeros((2, 1)), u=np.zeros((10, 1)))
    kw.update(args)
    x0 = kw.pop("x0", None)
    with pytest.raises(exc, match=match):
        lsim(kw["A"], kw["B"], kw["C"], kw["D"], kw["u"], x0=x0)
