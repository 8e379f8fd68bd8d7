"""The three controllers as LTI objects reproduce the paper's step-by-step laws (19), (21)-(22), (23)-(24)."""

import numpy as np
import pytest
from conftest import random_system_with_zeros

from studio.errors import DesignError, DimensionError, StructureError
from studio.loop import closed_loop_matrix
from studio.smc import (
    build_controller,
    controllability_indices,
    design_surface,
    observer_blocks,
    observer_gain,
    place,
    sigma_coordinates,
    surface_from_M,
    surface_from_S,
)
from studio.structure import canonical_form

PAPER_S = [[0.123, 0.00058]]


def _setup(quarter_car_plants, *, S=None, radius=0.3):
    model, system = quarter_car_plants
    cf = canonical_form(model.A, model.B, model.C)
    surf = surface_from_S(cf, S, model.C, model.B) if S is not None else design_surface(cf, radius=radius)
    return model, system, cf, surf


def _run_step_law(kind, plant, cf, surf, Phi, L, w, N):
    """Closed loop with the law written step by step as in paper.md (the reference)."""
    sc = sigma_coordinates(cf, surf.S)
    r_, n1, q, m = cf.sizes
    n, p = cf.n, cf.p
    A43, A44 = sc.block(4, 3), sc.block(4, 4)
    E1T = cf.T.T[:q, :]
    S = np.asarray(surf.S)
    x = np.zeros(n)
    d_prev = np.zeros(m)
    s_prev = np.zeros(m)
    Axx, Axm, Asx, Cm, _ = observer_blocks(cf, S)
    xi_hat = np.zeros(n - p)
    us = []
    for k in range(N):
        e_y = plant.C @ x  # target 0: the error is the output
        sigma = S @ e_y
        e_y1 = E1T @ e_y
        u = (Phi - A44) @ sigma - A43 @ e_y1  # (19)
        if kind == "smc_de":
            d = d_prev + sigma - Phi @ s_prev  # (21)
            u = u - d  # (22)
            d_prev, s_prev = d, sigma
        if kind == "smc_seo":
            if k == 0:
                xi_hat = -L @ sigma  # the LTI object starts at rest, w = xi_hat + L sigma = 0
            u = u - Asx @ xi_hat  # (23)
        us.append(u)
        x = plant.A @ x + plant.B @ u + w[k]
        if kind == "smc_seo":
            sigma_next = S @ (plant.C @ x)
            y_m = np.concatenate([e_y1, sigma])
            xi_hat = Axx @ xi_hat + Axm @ y_m - L @ (sigma_next - Phi @ sigma)  # (24)
    return np.array(us)


def _run_lti(ctrl, plant, w, N):
    n = plant.n
    x = np.zeros(n)
    xc = np.zeros(ctrl.nc)
    us = []
    for k in range(N):
        e_y = plant.C @ x
        u = ctrl.Ck @ xc + ctrl.Dk @ e_y
        xc = ctrl.Ak @ xc + ctrl.Bk @ e_y
        us.append(u)
        x = plant.A @ x + plant.B @ u + w[k]
    return np.array(us)


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
@pytest.mark.parametrize("on", ["model", "system"])
@pytest.mark.parametrize("phi", [0.0, 0.4])
def test_lti_object_equals_step_law(quarter_car_plants, kind, on, phi):
    model, system, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    plant = model if on == "model" else system
    Phi = np.array([[phi]])
    ctrl = build_controller(kind, cf, surf, Phi, Ts=model.Ts)
    rng = np.random.default_rng(3)
    N = 400
    w = rng.standard_normal((N, 4)) * 1e-3  # disturbance F of (1)
    u_lti = _run_lti(ctrl, plant, w, N)
    u_ref = _run_step_law(kind, plant, cf, surf, Phi, ctrl.L, w, N)
    assert np.max(np.abs(u_lti - u_ref)) <= 1e-9 * np.max(np.abs(u_ref))


def test_surface_normalisation_and_sliding_matrix(quarter_car_plants):
    model, system, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    S = np.asarray(surf.S)
    assert np.allclose(S @ model.C @ model.B, np.eye(1), atol=1e-12)
    # same surface as the paper's S: proportional rows
    P0 = np.array(PAPER_S[0])
    assert abs(S[0, 0] * P0[1] - S[0, 1] * P0[0]) < 1e-9 * np.linalg.norm(S) * np.linalg.norm(P0)
    sc = sigma_coordinates(cf, S)
    # input matrix in sigma coordinates is [0; 0; 0; I]
    assert np.allclose(sc.Bbar, np.r_[np.zeros((3, 1)), np.eye(1)], atol=1e-10)
    # second way: the top-left (n-m) block of Abar is the sliding matrix (methods.md §1.2)
    lam = np.linalg.eigvals(sc.Abar[:3, :3])
    assert np.allclose(np.sort_complex(lam), np.sort_complex(surf.eigenvalues), atol=1e-8)
    assert np.allclose(surf.fixed, [1.0])
    assert np.allclose(surf.near_fixed, [np.exp(-0.005 * 9000 / 1200)], atol=2e-3)
    assert abs(surf.movable[0] - 0.3133) < 1e-3


def test_design_surface_meets_radius(quarter_car_plants):
    _, _, cf, surf = _setup(quarter_car_plants, radius=0.3)
    assert np.max(np.abs(surf.movable)) <= 0.3 + 1e-9
    assert np.max(np.abs(surf.movable)) >= 0.3 - 1e-6  # least gain: on the disk boundary
    with pytest.raises(DesignError, match="radius"):
        design_surface(cf, radius=1.5)


def test_separation_with_observer_on_model(quarter_car_plants):
    """With an exact model, λ(closed loop of (23)-(24)) = sliding ∪ λ(Φ) ∪ observer (methods.md §1.3)."""
    model, _, cf, surf = _setup(quarter_car_plants, radius=0.3)
    Phi = np.array([[0.2]])
    ctrl = build_controller("smc_seo", cf, surf, Phi, Ts=model.Ts, radius=0.5)
    Axx, _, Asx, _, _ = observer_blocks(cf, surf.S)
    obs = np.linalg.eigvals(Axx + ctrl.L @ Asx)
    assert np.allclose(np.sort(obs.real), [0.25, 0.5], atol=1e-8)
    expected = np.concatenate([surf.eigenvalues, [0.2], obs])
    got = np.linalg.eigvals(closed_loop_matrix(model.A, model.B, model.C, ctrl))
    assert np.allclose(np.sort_complex(got), np.sort_complex(expected), atol=1e-6)


def test_deadbeat_observer_is_nilpotent(quarter_car_plants):
    model, _, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    ctrl = build_controller("smc_seo", cf, surf, np.zeros((1, 1)), Ts=model.Ts)
    Axx, _, Asx, _, _ = observer_blocks(cf, surf.S)
    F = Axx + ctrl.L @ Asx
    assert np.max(np.abs(np.linalg.matrix_power(F, 2))) < 1e-8 * np.max(np.abs(F))


def test_estimator_identity(quarter_car_plants):
    """(21)-(22): sigma[k+1] = Phi sigma[k] + omega[k] - omega[k-1] (methods.md §1.3)."""
    model, system, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    Phi = np.array([[0.3]])
    ctrl = build_controller("smc_de", cf, surf, Phi, Ts=model.Ts)
    smc = build_controller("smc", cf, surf, Phi, Ts=model.Ts)
    sc = sigma_coordinates(cf, surf.S)
    rng = np.random.default_rng(0)
    N = 200
    w = rng.standard_normal((N, 4)) * 1e-3
    x = np.zeros(4)
    xc = np.zeros(2)
    S = np.asarray(surf.S)
    sig, om = [], []
    for k in range(N):
        e = model.C @ x
        u = ctrl.Ck @ xc + ctrl.Dk @ e
        xc = ctrl.Ak @ xc + ctrl.Bk @ e
        z = sc.T_z @ x
        # omega = A41 e_x0 + A42 e_x1 + F_sigma: what law (19) leaves in sigma[k+1] - Phi sigma[k]
        om.append(sc.Abar[3, :2] @ z[:2] + (sc.T_z @ w[k])[3])
        sig.append(S @ e)
        x = model.A @ x + model.B @ u + w[k]
    sig, om = np.array(sig)[:, 0], np.array(om)
    lhs = sig[2:]
    rhs = 0.3 * sig[1:-1] + om[1:-1] - om[:-2]
    assert np.max(np.abs(lhs - rhs)) < 1e-10 * np.max(np.abs(sig))
    del smc


def test_non_minimum_phase_is_refused():
    rng = np.random.default_rng(1)
    A, B, C = random_system_with_zeros(rng, n=5, m=1, p=2, zeros=[1.8])
    cf = canonical_form(A, B, C)
    with pytest.raises(StructureError, match="non-minimum phase"):
        design_surface(cf, radius=0.5)
    with pytest.raises(StructureError, match="non-minimum phase"):
        surface_from_M(cf, np.zeros((1, 1)))


@pytest.mark.parametrize("seed", range(3))
def test_design_surface_multi_input(seed):
    """m = 2, p = 4, n = 6 with one stable zero: the movable sliding eigenvalues land in the disk, and the
    full closed loop of (23)-(24) on the model separates (second way: eigenvalues)."""
    rng = np.random.default_rng(seed)
    A, B, C = random_system_with_zeros(rng, n=6, m=2, p=4, zeros=[0.4], scale=0.3)
    cf = canonical_form(A, B, C)
    assert cf.sizes == (1, 1, 2, 2)
    surf = design_surface(cf, radius=0.5)
    assert np.max(np.abs(surf.movable)) <= 0.5 + 1e-9
    Phi = np.diag([0.1, 0.2])
    ctrl = build_controller("smc_seo", cf, surf, Phi, Ts=1.0, radius=0.3)
    Axx, _, Asx, _, _ = observer_blocks(cf, surf.S)
    expected = np.concatenate([surf.eigenvalues, [0.1, 0.2], np.linalg.eigvals(Axx + ctrl.L @ Asx)])
    got = np.linalg.eigvals(closed_loop_matrix(A, B, C, ctrl))
    assert np.allclose(np.sort_complex(got), np.sort_complex(expected), atol=1e-6)


def test_leaky_estimator_removes_the_unit_circle_mode(quarter_car_plants):
    """leak = 1 is the paper's (21); leak < 1 moves the closed-loop eigenvalue at z = 1 (the invariant
    zero meeting the estimator's integrator) inside the unit circle, on model and system alike."""
    model, system, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    Phi = np.zeros((1, 1))
    paper = build_controller("smc_de", cf, surf, Phi, Ts=model.Ts)
    same = build_controller("smc_de", cf, surf, Phi, Ts=model.Ts, leak=1.0)
    assert np.array_equal(paper.Ak, same.Ak) and np.array_equal(paper.Dk, same.Dk)
    for P in (model, system):
        lam = np.abs(np.linalg.eigvals(closed_loop_matrix(P.A, P.B, P.C, paper)))
        assert np.min(np.abs(lam - 1.0)) < 1e-9
        leaky = build_controller("smc_de", cf, surf, Phi, Ts=model.Ts, leak=0.98)
        lam2 = np.abs(np.linalg.eigvals(closed_loop_matrix(P.A, P.B, P.C, leaky)))
        assert np.max(lam2) < 1.0 - 1e-6
    with pytest.raises(DesignError, match="leak"):
        build_controller("smc_de", cf, surf, Phi, Ts=model.Ts, leak=1.5)


# ------------------------------------------------------------------ several drives: half car (m = 2), full car (m = 4)

HALF_MODEL = dict(m_c=1200.0, I_p=1800.0, a_f=1.1, a_r=1.5, c_cf=44000.0, d_cf=3400.0, m_wf=80.0, c_wf=400000.0,
                  c_cr=36000.0, d_cr=2600.0, m_wr=70.0, c_wr=400000.0)
HALF_SYSTEM = dict(m_c=1380.0, I_p=2070.0, a_f=1.2, a_r=1.4, c_cf=38720.0, d_cf=2890.0, m_wf=88.0, c_wf=400000.0,
                   c_cr=31680.0, d_cr=2275.0, m_wr=77.0, c_wr=400000.0)


def _full_params(spread):
    p = dict(m_c=1200.0, I_p=1800.0, I_r=450.0, a_f=1.1, a_r=1.5, t_f=0.75, t_r=0.75)
    corner = {"f": (22000.0, 1700.0, 40.0, 200000.0), "r": (18000.0, 1300.0, 35.0, 200000.0)}
    for i, c in enumerate(("fl", "fr", "rl", "rr")):
        for k, v in zip(("c_c", "d_c", "m_w", "c_w"), corner[c[0]]):
            p[f"{k}{c}"] = v * (1 + spread * (-1) ** (i + len(k)))
    if spread:
        p.update(m_c=1380.0, I_p=2070.0, I_r=500.0, a_f=1.2, a_r=1.4)
    return p


_RIGS = {}


def _rig(name):
    """(model, system, canonical form) of the half or full car at Ts = 5 ms (built once)."""
    if name not in _RIGS:
        from studio.discretize import discretize
        from studio.plant import full_car, half_car

        if name == "half":
            sp, pm, ps = half_car(), HALF_MODEL, HALF_SYSTEM
        else:
            sp, pm, ps = full_car(), _full_params(0.0), _full_params(0.1)
        model, system = discretize(sp, pm, 0.005), discretize(sp, ps, 0.005)
        _RIGS[name] = (model, system, canonical_form(model.A, model.B, model.C))
    return _RIGS[name]


_SURF = {}


def _auto(name):
    if name not in _SURF:
        _SURF[name] = design_surface(_rig(name)[2], radius="auto")
    return _SURF[name]


def test_auto_surface_half_car_near_fixed_are_the_suspension_zeros():
    """radius="auto" on the half car: the two movable sliding eigenvalues go to 0, the two near-fixed ones sit
    at exp(-Ts c/d) of each axle (the continuous zeros s = -c/d of heave/pitch outputs), and the result says
    so; second way: λ of the top-left (n-m) block of Ā in σ coordinates equals the claimed set."""
    model, _, cf = _rig("half")
    surf = _auto("half")
    assert surf.how == "auto" and surf.radius < 1e-5 and np.max(np.abs(surf.movable)) < 1e-5
    expected = np.sort([np.exp(-0.005 * HALF_MODEL["c_cf"] / HALF_MODEL["d_cf"]),
                        np.exp(-0.005 * HALF_MODEL["c_cr"] / HALF_MODEL["d_cr"])])
    assert np.allclose(np.sort(surf.near_fixed.real), expected, atol=2e-3)
    assert np.allclose(surf.fixed, [1.0, 1.0], atol=1e-8)
    assert "near-fixed" in surf.limited_by and "exp(-Ts c/d)" in surf.limited_by
    sc = sigma_coordinates(cf, surf.S)
    n, m = cf.n, cf.m
    Asl = sc.Abar[: n - m, : n - m]
    lam = np.linalg.eigvals(Asl)
    # fixed and near-fixed: eigenvalues well conditioned; the movable pair is nilpotent (dead-beat sliding)
    for z in np.concatenate([surf.fixed, surf.near_fixed]):
        assert np.min(np.abs(lam - z)) < 1e-6
    char = np.poly(Asl)  # (z-1)^2 (z-z1)(z-z2) z^2: the last two coefficients vanish
    assert np.max(np.abs(char[-2:])) < 1e-9 * np.max(np.abs(char))
    # the old disk search stopped at 0.935 (it counted the near-fixed modes as movable); now a disk works
    disk = design_surface(cf, radius=0.5)
    assert np.max(np.abs(disk.movable)) <= 0.5 + 1e-9 and disk.near_fixed.size == 2


def test_auto_surface_quarter_car_states_the_limit(quarter_car_plants):
    model, _, cf, _ = _setup(quarter_car_plants, S=PAPER_S)
    surf = design_surface(cf, radius="auto")
    assert abs(surf.movable[0]) < 1e-8 and np.allclose(surf.near_fixed, [np.exp(-0.005 * 9000 / 1200)], atol=2e-3)
    assert "1 invariant zero" in surf.limited_by
    with pytest.raises(DesignError, match="auto"):
        design_surface(cf, radius="smallest")


def test_auto_surface_full_car():
    """radius="auto" on the full car (reduced triple 6 states, 4 drives, 3 outputs): the three movable sliding
    eigenvalues dead-beat, the three near-fixed ones at exp(-Ts c/d) of the suspensions (fr, rl, rr: the
    continuous zeros s = -c/d of the body-and-one-wheel outputs), the four z = 1 zeros fixed; the text says
    so. Second way: the characteristic polynomial of the top-left (n-m) block of Ā in σ coordinates."""
    _, _, cf = _rig("full")
    surf = _auto("full")
    assert surf.fixed.size == 4 and np.allclose(surf.fixed, 1.0, atol=1e-6)
    sc = sigma_coordinates(cf, surf.S)
    Asl = sc.Abar[: cf.n - cf.m, : cf.n - cf.m]
    lam = np.linalg.eigvals(Asl)
    assert np.allclose(np.sort_complex(lam), np.sort_complex(surf.eigenvalues), atol=1e-7)
    expected = np.sort([np.exp(-0.005 * 22000 / 1700)] + 2 * [np.exp(-0.005 * 18000 / 1300)])
    assert surf.near_fixed.size == 3 and np.allclose(np.sort(surf.near_fixed.real), expected, atol=2e-3)
    assert surf.movable.size == 3 and surf.radius < 1e-9
    # (z - 1)^4 (z - z1)(z - z2)(z - z3) z^3: the three lowest coefficients vanish
    char = np.poly(Asl)
    assert np.max(np.abs(char[-3:])) < 1e-10 * np.max(np.abs(char))
    assert surf.reduced_zeros.size == 3
    for words in ("4 invariant zero(s)", "3 near-fixed mode(s)", "2 exact, 1 near", "exp(-Ts c/d)",
                  "3 movable eigenvalue(s) are placed at 0", "decoupled"):
        assert words in surf.limited_by, words


def test_auto_surface_is_fast_and_disk_sets_the_near_fixed_aside():
    """The decoupled placement replaces the Nelder–Mead search over 12 gains (15-30 s before): a fresh auto
    design takes well under a few seconds; a disk design puts the movable three inside the disk, on its
    boundary (least gain), and sets the same three modes aside."""
    import time

    _, _, cf = _rig("full")
    t0 = time.perf_counter()
    design_surface(cf, radius="auto")
    assert time.perf_counter() - t0 < 3.0
    disk = design_surface(cf, radius=0.6)
    assert disk.near_fixed.size == 3 and disk.movable.size == 3
    assert np.max(np.abs(disk.movable)) <= 0.6 + 1e-9 and np.max(np.abs(disk.movable)) > 0.6 - 1e-6
    # the least-gain surface has a smaller M than the dead-beat one
    assert np.linalg.norm(disk.M) < np.linalg.norm(_auto("full").M)


@pytest.mark.parametrize("rig", ["half", "full"])
def test_decoupled_placement_block_triangularises_the_sliding_matrix(rig):
    """_decoupled_placement: with the X of its Riccati iteration, w = y1 - X x1 makes Ã - B̃MC̃ block
    triangular; the placed block has exactly the requested poles and the x1 block keeps the near-fixed ones
    (second way: eigenvalues of the whole sliding matrix, computed without X)."""
    import scipy.linalg as sla

    from studio.smc import _decoupled_placement

    _, _, cf = _rig(rig)
    r, n1, q, m = cf.sizes
    poles = np.linspace(0.2, 0.5, q)
    M = _decoupled_placement(cf, poles)
    At, Bt, Ct = cf.reduced_triple()
    As = At - Bt @ M @ Ct
    lam = np.linalg.eigvals(As)
    for z in poles:
        assert np.min(np.abs(lam - z)) < 1e-8
    others = np.array([l for l in lam if np.min(np.abs(poles - l)) > 1e-6])
    assert others.size == n1 and np.all(np.abs(others - 0.935) < 5e-3)
    # X from the x1 block: the invariant subspace of the n1 slow eigenvalues is the graph of a map x1 -> y1
    w, V = sla.eig(As)
    Vs = V[:, [i for i in range(len(w)) if np.min(np.abs(poles - w[i])) > 1e-6]]
    X = np.real(Vs[n1:] @ np.linalg.inv(Vs[:n1]))
    A22, A23, A24 = cf.block(2, 2), cf.block(2, 3), cf.block(2, 4)
    A32, A33, A34 = cf.block(3, 2), cf.block(3, 3), cf.block(3, 4)
    Ab23, Ab33 = A23 - A24 @ M, A33 - A34 @ M
    assert np.linalg.norm(A32 + Ab33 @ X - X @ A22 - X @ Ab23 @ X) < 1e-10 * max(1.0, np.linalg.norm(A32))


def _observability_index(Axx, Asx):
    k = Axx.shape[0]
    for nu in range(1, k + 1):
        O = np.vstack([Asx @ np.linalg.matrix_power(Axx, i) for i in range(nu)])
        if np.linalg.matrix_rank(O) == k:
            return nu
    return None


@pytest.mark.parametrize("rig", ["half", "full"])
def test_observer_poles_placed_exactly_for_several_drives(rig):
    """m > 1: radius poles are the eigenvalues of A_ξξ + L A_σξ; dead-beat is nilpotent of the observability
    index (second way: rank of the observability matrix), not of order n - p."""
    _, _, cf = _rig(rig)
    surf = _auto(rig)
    Axx, _, Asx, _, _ = observer_blocks(cf, surf.S)
    k = Axx.shape[0]
    L = observer_gain(Axx, Asx, radius=0.6)
    lam = np.sort(np.linalg.eigvals(Axx + L @ Asx).real)
    assert np.allclose(lam, np.linspace(0.3, 0.6, k), atol=1e-8)
    L0 = observer_gain(Axx, Asx, poles="deadbeat")
    F = Axx + L0 @ Asx
    nu = _observability_index(Axx, Asx)
    assert nu < k or cf.m == 1
    assert np.max(np.abs(np.linalg.matrix_power(F, nu))) < 1e-8 * max(1.0, np.max(np.abs(F)))
    poles = [0.2, 0.2, 0.5 + 0.1j, 0.5 - 0.1j][:k] if k == 4 else None
    if poles is not None:
        L2 = observer_gain(Axx, Asx, poles=poles)
        F2 = Axx + L2 @ Asx
        assert np.allclose(np.sort_complex(np.linalg.eigvals(F2)), np.sort_complex(poles), atol=1e-6)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("m", [2, 3])
def test_place_repeated_and_complex_poles(seed, m):
    rng = np.random.default_rng(seed)
    n = 6
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    kappa = controllability_indices(A, B)
    assert sum(kappa) == n and len(kappa) == m
    for poles in ([0.0] * n, [0.3] * 3 + [0.5 + 0.2j, 0.5 - 0.2j, -0.1], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]):
        K = place(A, B, poles, seed=seed)
        Acl = A - B @ K
        target = np.asarray(poles, complex)
        if np.allclose(target, 0):
            # nilpotent of index max κ (Rosenbrock): A^κmax = 0 and not before
            P = np.linalg.matrix_power(Acl, max(kappa))
            assert np.max(np.abs(P)) < 1e-8 * max(1.0, np.linalg.norm(Acl)) ** max(kappa)
        else:
            # repeated poles: the characteristic polynomial, not the (ill-conditioned) eigenvalues
            assert np.allclose(np.poly(Acl), np.real(np.poly(target)), atol=1e-8)
    with pytest.raises(StructureError, match="not controllable"):
        place(A, np.zeros((n, m)), [0.0] * n)
    with pytest.raises(DimensionError):
        place(A, B, [0.5 + 0.1j] + [0.0] * (n - 1))


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
@pytest.mark.parametrize("rig", ["half", "full"])
@pytest.mark.parametrize("on", ["model", "system"])
def test_lti_object_equals_step_law_several_drives(rig, kind, on):
    model, system, cf = _rig(rig)
    plant = model if on == "model" else system
    surf = _auto(rig)
    Phi = np.diag(np.linspace(0.3, 0.6, cf.m))
    ctrl = build_controller(kind, cf, surf, Phi, Ts=0.005, **({"radius": 0.6} if kind == "smc_seo" else {}))
    rng = np.random.default_rng(3)
    N = 300
    w = rng.standard_normal((N, cf.n)) * 1e-4
    u_lti = _run_lti(ctrl, plant, w, N)
    u_ref = _run_step_law(kind, plant, cf, surf, Phi, ctrl.L, w, N)
    assert np.all(np.isfinite(u_ref))
    assert np.max(np.abs(u_lti - u_ref)) <= 1e-9 * np.max(np.abs(u_ref))


@pytest.mark.parametrize("rig", ["half", "full"])
def test_separation_several_drives(rig):
    """On the model, λ(loop of (23)-(24)) = sliding ∪ λ(Φ) ∪ observer (methods.md §1.3), by eigenvalues; the
    surface is a disk design here (distinct, well-conditioned eigenvalues)."""
    model, _, cf = _rig(rig)
    surf = design_surface(cf, radius=0.5) if rig == "half" else _auto(rig)
    Phi = np.diag(np.linspace(0.1, 0.2, cf.m))
    ctrl = build_controller("smc_seo", cf, surf, Phi, Ts=0.005, radius=0.3)
    Axx, _, Asx, _, _ = observer_blocks(cf, surf.S)
    obs = np.linalg.eigvals(Axx + ctrl.L @ Asx)
    expected = np.concatenate([surf.eigenvalues, np.diag(Phi), obs])
    got = np.linalg.eigvals(closed_loop_matrix(model.A, model.B, model.C, ctrl))
    assert np.allclose(np.sort_complex(got), np.sort_complex(expected), atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_auto_surface_without_near_zeros_places_every_sliding_eigenvalue(seed):
    """A random m = 2, p = 4 system with one zero: the zero of its (square) reduced triple holds no sliding
    eigenvalue (it is sensitive to M), so the decoupled placement, which leaves the x1 block apart, is not
    accepted and the search places all n1 + q eigenvalues at 0; second way: a power of the sliding matrix
    vanishes (nilpotent)."""
    rng = np.random.default_rng(seed)
    A, B, C = random_system_with_zeros(rng, n=6, m=2, p=4, zeros=[0.4], scale=0.3)
    cf = canonical_form(A, B, C)
    surf = design_surface(cf, radius="auto")
    assert surf.near_fixed.size == 0 and surf.movable.size == 3
    assert np.allclose(surf.fixed, [0.4])
    At, Bt, Ct = cf.reduced_triple()
    As = At - Bt @ surf.M @ Ct
    assert np.max(np.abs(np.linalg.matrix_power(As, As.shape[0]))) < 1e-6 * max(1.0, np.linalg.norm(As)) ** 3
    assert "least squares" in surf.limited_by or "Nelder" in surf.limited_by
