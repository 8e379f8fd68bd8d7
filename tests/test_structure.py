"""Canonical form (methods.md §1.1) and invariant zeros, cross-checked with the Rosenbrock pencil."""

import numpy as np
import pytest
import scipy.linalg as sla
from conftest import random_system_with_zeros

from studio.errors import StructureError
from studio.structure import canonical_form, invariant_zeros, rosenbrock_singular_values


def _check_form(A, B, C, cf):
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    r, n1, q, _ = cf.sizes
    scale = max(1.0, np.linalg.norm(A), np.linalg.norm(B), np.linalg.norm(C))
    # similarity is exact
    assert np.allclose(cf.T_can @ A @ cf.T_can_inv, cf.A, atol=1e-10 * scale)
    # top n-m rows of B vanish, B2 nonsingular
    assert np.max(np.abs(cf.B[: n - m])) < 1e-10 * scale
    assert np.allclose(cf.B[n - m :], cf.B2)
    assert np.linalg.matrix_rank(cf.B2) == m
    # C = [0 T], T orthogonal
    assert np.max(np.abs(cf.C[:, : n - p])) < 1e-10 * scale
    assert np.allclose(cf.C[:, n - p :], cf.T, atol=1e-12)
    assert np.allclose(cf.T.T @ cf.T, np.eye(p), atol=1e-12)
    # A21 = A31 = 0: the zeros block is seen neither by x1 nor by y1
    if r and n - m > r:
        assert np.max(np.abs(cf.A[r : n - m, :r])) < 1e-9 * scale


def _rosenbrock_drops(A, B, C, z, n, m):
    sv = rosenbrock_singular_values(A, B, C, None, z)
    return sv[-1] < 1e-8 * sv[0]


def test_quarter_car_form_and_zeros(quarter_car_plants):
    model, system = quarter_car_plants
    for P in (model, system):
        cf = canonical_form(P.A, P.B, P.C)
        _check_form(P.A, P.B, P.C, cf)
        assert cf.sizes == (1, 1, 1, 1)
        # z = 1 is the exact invariant zero (a constant base offset is not measured)
        assert np.allclose(cf.zeros, [1.0], atol=1e-9)
        assert _rosenbrock_drops(P.A, P.B, P.C, cf.zeros[0], 4, 1)
        # second way: SLICOT AB08ND via slycot
        z2 = invariant_zeros(P.A, P.B, P.C)
        assert np.allclose(np.sort_complex(z2), np.sort_complex(cf.zeros), atol=1e-8)
        # a near-zero exp(-Ts c_c/d_c) is *not* counted: the pencil keeps full rank there
        znear = np.exp(-P.Ts * P.params["c_c"] / P.params["d_c"])
        assert not _rosenbrock_drops(P.A, P.B, P.C, znear, 4, 1)


@pytest.mark.parametrize("seed", range(6))
def test_random_nonsquare_with_known_zeros(seed):
    rng = np.random.default_rng(seed)
    zeros = [0.5, 1.3]
    A, B, C = random_system_with_zeros(rng, n=7, m=2, p=4, zeros=zeros)
    cf = canonical_form(A, B, C)
    _check_form(A, B, C, cf)
    assert cf.r == 2
    assert np.allclose(np.sort(cf.zeros.real), zeros, atol=1e-8)
    for z in cf.zeros:
        assert _rosenbrock_drops(A, B, C, z, 7, 2)
    assert not _rosenbrock_drops(A, B, C, 0.77, 7, 2)
    z2 = invariant_zeros(A, B, C)
    assert np.allclose(np.sort(z2.real), zeros, atol=1e-7)


@pytest.mark.parametrize("seed", range(6))
def test_random_square_zeros_equal_pencil(seed):
    rng = np.random.default_rng(100 + seed)
    n, m = 5, 2
    A = rng.standard_normal((n, n)) * 0.4
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((m, n))
    cf = canonical_form(A, B, C)
    _check_form(A, B, C, cf)
    assert cf.r == n - m
    # the finite generalized eigenvalues of the Rosenbrock pencil, computed independently here
    LHS = np.block([[A, B], [C, np.zeros((m, m))]])
    RHS = sla.block_diag(np.eye(n), np.zeros((m, m)))
    w = sla.eigvals(LHS, RHS)
    w = w[np.isfinite(w) & (np.abs(w) < 1e6)]  # infinite eigenvalues may come out huge, not inf
    assert np.allclose(np.sort_complex(w), np.sort_complex(cf.zeros), atol=1e-8)


@pytest.mark.parametrize("seed", range(4))
def test_random_nonsquare_generic_has_no_zeros(seed):
    rng = np.random.default_rng(200 + seed)
    A = rng.standard_normal((6, 6)) * 0.4
    B = rng.standard_normal((6, 1))
    C = rng.standard_normal((3, 6))
    cf = canonical_form(A, B, C)
    _check_form(A, B, C, cf)
    assert cf.r == 0 and invariant_zeros(A, B, C).size == 0


def test_rank_cb_deficient_is_a_clear_error():
    A = np.diag([0.5, 0.6, 0.7]) + np.diag([1.0, 1.0], 1)
    B = np.array([[0.0], [0.0], [1.0]])
    C = np.array([[1.0, 0.0, 0.0]])  # relative degree 3: CB = 0
    with pytest.raises(StructureError, match=r"rank\(CB\) = 0 < m = 1"):
        canonical_form(A, B, C)


def test_fewer_outputs_than_inputs():
    with pytest.raises(StructureError, match="p >= m"):
        canonical_form(np.eye(3) * 0.5, np.eye(3)[:, :2], np.eye(3)[:1])
