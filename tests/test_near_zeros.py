"""Exact and near invariant zeros of non-square systems (studio.structure.near_zeros, invariant_zeros).

Second ways: SLICOT AB08ND on random systems, the rank drop of the Rosenbrock matrix itself, and the zeros
of the *continuous* vehicle models mapped by exp(s Ts) (the near-zeros are the sampled images of them).
"""

import numpy as np
import pytest
import slycot
from conftest import MODEL, TS, random_system_with_zeros

from studio.discretize import discretize
from studio.errors import StructureError
from studio.plant import full_car, half_car, quarter_car
from studio.structure import NEAR_ZERO_RTOL, canonical_form, invariant_zeros, near_zeros, rosenbrock_singular_values

FULL = dict(m_c=1200.0, I_p=1800.0, I_r=450.0, a_f=1.1, a_r=1.5, t_f=0.75, t_r=0.75)
for _c in ("fl", "fr", "rl", "rr"):
    FULL.update({f"c_c{_c}": 22000.0 if _c[0] == "f" else 18000.0, f"d_c{_c}": 1700.0 if _c[0] == "f" else 1300.0,
                 f"m_w{_c}": 40.0 if _c[0] == "f" else 35.0, f"c_w{_c}": 200000.0})
HALF = dict(m_c=1200.0, I_p=1800.0, a_f=1.1, a_r=1.5, c_cf=44000.0, d_cf=3400.0, m_wf=80.0, c_wf=400000.0,
            c_cr=36000.0, d_cr=2600.0, m_wr=70.0, c_wr=400000.0)


def _ab08nd(A, B, C):
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    out = slycot.ab08nd(n, m, p, A.copy(), B.copy(), C.copy(), np.zeros((p, m)), equil="S")
    nu = int(out[0])
    if nu == 0:
        return np.zeros(0, complex)
    import scipy.linalg as sla

    z = sla.eig(out[-2][:nu, :nu], out[-1][:nu, :nu], right=False)
    return z[np.isfinite(z)]


def _smallest_sv(A, B, C, z):
    s = rosenbrock_singular_values(A, B, C, None, z)
    return s[-1] / s[0]


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("shape", [(7, 2, 4), (7, 4, 2)])
def test_invariant_zeros_agree_with_slicot_on_random_systems(seed, shape):
    """Tall and wide systems with planted zeros: the square-down route finds exactly them, as AB08ND does."""
    n, m, p = shape
    rng = np.random.default_rng(seed)
    if p >= m:
        A, B, C = random_system_with_zeros(rng, n=n, m=m, p=p, zeros=[0.5, -0.3])
    else:  # the dual of a tall system with those zeros has the same zeros
        A, B, C = random_system_with_zeros(rng, n=n, m=p, p=m, zeros=[0.5, -0.3])
        A, B, C = A.T, C.T, B.T
    z = invariant_zeros(A, B, C)
    assert np.allclose(np.sort(z.real), [-0.3, 0.5], atol=1e-7) and np.allclose(z.imag, 0, atol=1e-7)
    assert np.allclose(np.sort(_ab08nd(A, B, C).real), [-0.3, 0.5], atol=1e-7)
    nz = near_zeros(A, B, C)
    assert np.allclose(np.sort(nz.values.real), [-0.3, 0.5], atol=1e-7) and nz.exact.all()


@pytest.mark.parametrize("seed", range(4))
def test_generic_nonsquare_system_has_neither_zeros_nor_near_zeros(seed):
    rng = np.random.default_rng(300 + seed)
    A = rng.standard_normal((6, 6)) * 0.4
    B = rng.standard_normal((6, 2))
    C = rng.standard_normal((4, 6))
    assert invariant_zeros(A, B, C).size == 0
    nz = near_zeros(A, B, C)
    assert nz.size == 0 and nz.level > 0


def test_a_perturbed_zero_becomes_a_near_zero():
    """An exact zero moved off by a perturbation of size eps: not an invariant zero any more, a near-zero
    whose balanced distance is of the order of eps (and shrinks with it)."""
    rng = np.random.default_rng(7)
    A, B, C = random_system_with_zeros(rng, n=6, m=2, p=3, zeros=[0.6])
    E = rng.standard_normal(C.shape)
    dists = []
    for eps in (1e-5, 1e-6):
        Ce = C + eps * E / np.linalg.norm(E)
        assert invariant_zeros(A, B, Ce).size == 0
        nz = near_zeros(A, B, Ce)
        assert nz.size == 1 and not nz.exact[0] and abs(nz.values[0] - 0.6) < 1e-3
        dists.append(nz.distance[0])
    assert 5 < dists[0] / dists[1] < 20  # linear in eps
    with pytest.raises(StructureError, match="rtol"):
        near_zeros(A, B, C, rtol=2.0)


def test_full_car_reduced_triple_zeros_at_the_suspensions_where_slicot_finds_none():
    """The full car's reduced triple (6 states, 4 drives, 3 outputs) has two exact zeros and one near-zero at
    exp(-Ts c/d) of the front and rear suspensions: the continuous zeros s = -c/d (computed in continuous time,
    an independent route) mapped by exp(s Ts); the Rosenbrock matrix loses rank at the exact ones (second way);
    SLICOT AB08ND reports none."""
    d = discretize(full_car(), FULL, TS)
    cf = canonical_form(d.A, d.B, d.C)
    assert cf.sizes == (4, 3, 3, 4)
    At, Bt, Ct = cf.reduced_triple()
    nz = near_zeros(At, Bt, Ct)
    Ac, Bc, Cc = full_car().matrices(FULL)
    zc = invariant_zeros(Ac, Bc, Cc)
    slow = np.sort(np.exp(zc[np.abs(zc) > 1.0].real * TS))  # the three s = -c/d (fr, rl, rr)
    assert slow.size == 3
    assert np.allclose(np.sort(nz.values.real), slow, atol=5e-4)
    assert np.allclose(np.sort(slow), np.sort([np.exp(-TS * 22000 / 1700)] + 2 * [np.exp(-TS * 18000 / 1300)]))
    assert int(nz.exact.sum()) == 2 and nz.size == 3
    for z, exact in zip(nz.values, nz.exact):
        Bn = Bt / np.linalg.norm(Bt, 2)
        assert (_smallest_sv(At, Bn, Ct, z) < 1e-12) == bool(exact)
    assert np.all(nz.distance[~nz.exact] < NEAR_ZERO_RTOL * nz.level)
    assert np.allclose(np.sort(invariant_zeros(At, Bt, Ct).real), np.sort(nz.values[nz.exact].real), atol=1e-9)
    assert _ab08nd(At, Bt, Ct).size == 0  # why studio.structure squares the system down instead


def test_sampled_plants_keep_z_one_exact_and_the_suspension_zeros_only_approximately():
    """Quarter and half car plants (p > m): z = 1 exact (constant post offsets), exp(-Ts c/d) near."""
    for sp, p, znear in ((quarter_car(), MODEL, [np.exp(-TS * MODEL["c_c"] / MODEL["d_c"])]),
                         (half_car(), HALF, [np.exp(-TS * 36000 / 2600), np.exp(-TS * 44000 / 3400)])):
        d = discretize(sp, p, TS)
        nz = near_zeros(d.A, d.B, d.C)
        exact, near = nz.values[nz.exact], nz.values[~nz.exact]
        assert np.allclose(exact, 1.0, atol=1e-7) and exact.size == d.m
        assert np.allclose(np.sort(invariant_zeros(d.A, d.B, d.C).real), np.ones(d.m), atol=1e-7)
        for z in znear:  # each suspension zero has a near-zero next to it
            assert np.min(np.abs(near - z)) < 2e-3
        assert np.all(nz.distance[~nz.exact] > 1e-9 * nz.level)
