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
    with_anti_windup,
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


# ------------------------------------------------------------------ anti-windup (methods.md §9)


def _actuator(lo, hi, rate_step):
    """The actuator the tests saturate with: rate limit, then stroke (as studio.kernels applies them)."""
    state = {"prev": 0.0}

    def apply(v):
        if rate_step is not None:
            v = np.clip(v, state["prev"] - rate_step, state["prev"] + rate_step)
        v = np.clip(v, lo, hi)
        state["prev"] = v
        return v

    return apply


def _run_step_law_saturated(kind, plant, cf, surf, Phi, L, w, u_ff, N, act, *, r=None, leak=1.0, anti_windup=True):
    """The paper's laws written step by step, fed the drive actually applied (methods.md §9):
    (22) ``d[k] = λ d[k-1] + σ[k] - Φσ[k-1] - Δ[k-1]``, (24) with the innovation ``σ[k+1] - Φσ[k] - Δ[k]``.
    The plant sees the saturated total drive ``sat(u_ff + u_fb)``; e_y = y - r (r = 0 by default)."""
    sc = sigma_coordinates(cf, surf.S)
    r_, n1, q, m = cf.sizes
    n, p = cf.n, cf.p
    A43, A44 = sc.block(4, 3), sc.block(4, 4)
    E1T = cf.T.T[:q, :]
    S = np.asarray(surf.S)
    Axx, Axm, Asx, Cm, _ = observer_blocks(cf, S)
    x = np.zeros(n)
    d_prev, s_prev, dlt_prev = np.zeros(m), np.zeros(m), np.zeros(m)
    xi_hat = np.zeros(n - p)
    us, ds, dls = [], [], []
    r = np.zeros((N + 1, p)) if r is None else r
    for k in range(N):
        e_y = plant.C @ x - r[k]
        sigma = S @ e_y
        e_y1 = E1T @ e_y
        u = (Phi - A44) @ sigma - A43 @ e_y1  # (19)
        if kind == "smc_de":
            d = leak * d_prev + sigma - Phi @ s_prev - (dlt_prev if anti_windup else 0.0)  # (21) fed Δ
            u = u - d  # (22)
            d_prev, s_prev = d, sigma
            ds.append(d)
        if kind == "smc_seo":
            if k == 0:
                xi_hat = -L @ sigma
            u = u - Asx @ xi_hat  # (23)
        u_cmd = u_ff[k] + u
        u_app = act(u_cmd)
        dlt = u_app - u_cmd
        dlt_prev = dlt
        us.append(u_app)
        dls.append(dlt)
        x = plant.A @ x + plant.B @ u_app + w[k]
        if kind == "smc_seo":
            sigma_next = S @ (plant.C @ x - r[k + 1])
            y_m = np.concatenate([e_y1, sigma])
            innov = sigma_next - Phi @ sigma - (dlt if anti_windup else 0.0)
            xi_hat = Axx @ xi_hat + Axm @ y_m - L @ innov  # (24) fed Δ
    return np.array(us), np.array(dls), np.array(ds) if ds else None


def _run_lti_saturated(ctrl, plant, w, u_ff, N, act, *, r=None):
    """The controller object with its anti-windup input: ``xc+ = Ak xc + Bk e + Baw (u_applied - u_cmd)``."""
    x = np.zeros(plant.n)
    xc = np.zeros(ctrl.nc)
    us = []
    r = np.zeros((N + 1, plant.p)) if r is None else r
    for k in range(N):
        e_y = plant.C @ x - r[k]
        u_cmd = u_ff[k] + ctrl.Ck @ xc + ctrl.Dk @ e_y
        u_app = act(u_cmd)
        Baw = ctrl.Baw if ctrl.Baw is not None else np.zeros((ctrl.nc, u_cmd.size))
        xc = ctrl.Ak @ xc + ctrl.Bk @ e_y + Baw @ (u_app - u_cmd)
        us.append(u_app)
        x = plant.A @ x + plant.B @ u_app + w[k]
    return np.array(us)


def test_anti_windup_matrices_and_unchanged_lti_form(quarter_car_plants):
    """Baw = [-I/λ; 0] (estimator), L (observer), empty (direct law); (Ak, Bk, Ck, Dk) and the closed loop are
    those of the paper's laws, so the certificate does not change."""
    model, system, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    Phi = np.array([[0.3]])
    for kind, extra in (("smc", {}), ("smc_de", {"leak": 0.98}), ("smc_seo", {"poles": "deadbeat"})):
        paper = build_controller(kind, cf, surf, Phi, Ts=model.Ts, anti_windup=False, **extra)
        aw = build_controller(kind, cf, surf, Phi, Ts=model.Ts, anti_windup=True, **extra)
        assert paper.Baw is None and aw.anti_windup
        assert build_controller(kind, cf, surf, Phi, Ts=model.Ts, **extra).Baw is None  # default: the paper's law
        assert np.array_equal(with_anti_windup(paper).Baw, aw.Baw)  # second way: from the law's own data
        for k in ("Ak", "Bk", "Ck", "Dk"):
            assert np.array_equal(getattr(paper, k), getattr(aw, k))
        assert np.array_equal(closed_loop_matrix(system.A, system.B, system.C, paper),
                              closed_loop_matrix(system.A, system.B, system.C, aw))
        assert aw.Baw.shape == (aw.nc, 1)
    de = build_controller("smc_de", cf, surf, Phi, Ts=model.Ts, leak=0.98, anti_windup=True)
    assert np.allclose(de.Baw, [[-1 / 0.98], [0.0]])
    seo = build_controller("smc_seo", cf, surf, Phi, Ts=model.Ts, anti_windup=True)
    assert np.array_equal(seo.Baw, seo.L)
    assert set(de.as_dict()) == {"A", "B", "C", "D", "Baw"}
    with pytest.raises(DimensionError, match="Baw"):
        type(de)(**{**de.__dict__, "Baw": np.zeros((3, 1))})


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
@pytest.mark.parametrize("leak", [1.0, 0.97])
def test_anti_windup_law_without_limits_is_the_papers(quarter_car_plants, kind, leak):
    """Inside the limits (Δ = 0) the anti-windup law equals the paper's step by step."""
    model, system, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    Phi = np.array([[0.4]])
    extra = {"leak": leak} if kind == "smc_de" else {}
    ctrl = build_controller(kind, cf, surf, Phi, Ts=model.Ts, anti_windup=True, **extra)
    rng = np.random.default_rng(11)
    N = 400
    w = rng.standard_normal((N, 4)) * 1e-3
    none = _actuator(-np.inf, np.inf, None)
    u_lti = _run_lti_saturated(ctrl, system, w, np.zeros((N, 1)), N, none)
    if kind == "smc_de" and leak != 1.0:
        ref = _run_step_law_saturated(kind, system, cf, surf, Phi, ctrl.L, w, np.zeros((N, 1)), N,
                                      _actuator(-np.inf, np.inf, None), leak=leak)[0]
    else:
        ref = _run_step_law(kind, system, cf, surf, Phi, ctrl.L, w, N)
    assert np.max(np.abs(u_lti - ref)) <= 1e-9 * np.max(np.abs(ref))


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
@pytest.mark.parametrize("anti_windup", [True, False])
@pytest.mark.parametrize("leak", [1.0, 0.95])
def test_anti_windup_law_with_saturation_equals_step_law(quarter_car_plants, kind, anti_windup, leak):
    """With the stroke and rate limits acting, the LTI object with Baw reproduces the step-by-step law fed
    the applied drive (and without Baw the paper's law fed the commanded one)."""
    if kind != "smc_de" and leak != 1.0:
        pytest.skip("the leak belongs to the estimator")
    model, system, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    Phi = np.array([[0.3]])
    extra = {"leak": leak} if kind == "smc_de" else {}
    ctrl = build_controller(kind, cf, surf, Phi, Ts=model.Ts, anti_windup=anti_windup, **extra)
    N = 600
    w = np.zeros((N, 4))
    t = np.arange(N + 1)
    # target: the model's response to a drive whose sine peaks exceed the stroke and whose square-wave jumps
    # exceed the rate limit; the loop runs on the system, so the feedback works against model error too
    u_ff = (0.04 * np.sin(t * 0.03) + 0.02 * np.sign(np.sin(t * 0.011)))[:, None]
    xm = np.zeros(4)
    r = np.empty((N + 1, 2))
    for k in range(N + 1):
        r[k] = model.C @ xm
        xm = model.A @ xm + model.B @ u_ff[k]
    lo, hi, rate = -0.045, 0.045, 0.01  # 2 m/s at Ts = 5 ms
    u_lti = _run_lti_saturated(ctrl, system, w, u_ff, N, _actuator(lo, hi, rate), r=r)
    u_ref, dlt, _ = _run_step_law_saturated(kind, system, cf, surf, Phi, ctrl.L, w, u_ff, N, _actuator(lo, hi, rate),
                                            r=r, leak=leak, anti_windup=anti_windup)
    assert np.count_nonzero(dlt) > 50  # the limits act
    assert np.max(np.abs(u_lti - u_ref)) <= 1e-9 * np.max(np.abs(u_ref))


def test_saturated_estimator_still_estimates_the_disturbance(quarter_car_plants):
    """Second way (methods.md §1.3, §9): on the model, d[k] = ω[k-1] holds with the limits acting when the
    estimator is fed the applied drive; the paper's d integrates the deficit, d[k] = ω[k-1] + Δ[k-1]."""
    model, _, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    Phi = np.array([[0.3]])
    sc = sigma_coordinates(cf, surf.S)
    rng = np.random.default_rng(13)
    N = 500
    w = rng.standard_normal((N, 4)) * 2e-4
    t = np.arange(N + 1)
    u_ff = (0.04 * np.sin(t * 0.03) + 0.02 * np.sign(np.sin(t * 0.011)))[:, None]
    x_ref = np.zeros((N + 1, 4))
    for k in range(N):
        x_ref[k + 1] = model.A @ x_ref[k] + model.B @ u_ff[k]
    r = x_ref @ model.C.T
    for aw in (True, False):
        us, dlt, d = _run_step_law_saturated("smc_de", model, cf, surf, Phi, None, w, u_ff, N,
                                             _actuator(-0.045, 0.045, 0.01), r=r, anti_windup=aw)
        # ω[k] = A41 e_x0 + A42 e_x1 + (T_z w)_σ of the error state e_x = x - x_ref of that run
        x = np.zeros(4)
        om = []
        for k in range(N):
            z = sc.T_z @ (x - x_ref[k])
            om.append(sc.Abar[3, :2] @ z[:2] + (sc.T_z @ w[k])[3])
            x = model.A @ x + model.B @ us[k] + w[k]
        om = np.array(om)
        resid = d[1:, 0] - om[:-1] - (0.0 if aw else dlt[:-1, 0])
        assert np.count_nonzero(dlt) > 20  # the limits act
        assert np.max(np.abs(resid)) < 1e-9 * np.max(np.abs(d))
        if aw:
            assert np.max(np.abs(d)) < 0.1 * np.max(np.abs(dlt))  # d holds the disturbance, not the deficit


def test_saturated_observer_error_stays_dead_beat(quarter_car_plants):
    """Second way for (23)-(24): on the model the observer error ε = ξ - ξ̂ obeys ε+ = (A_ξξ + L A_σξ) ε
    whatever the actuator does when the observer is fed the applied drive (dead-beat: ε = 0 after two steps);
    fed the commanded drive, the deficit corrupts it."""
    model, _, cf, surf = _setup(quarter_car_plants, S=PAPER_S)
    Phi = np.array([[0.3]])
    sc = sigma_coordinates(cf, surf.S)
    N = 300
    errs = {}
    for aw in (True, False):
        ctrl = build_controller("smc_seo", cf, surf, Phi, Ts=model.Ts, anti_windup=aw)
        act = _actuator(-0.04, 0.04, 0.004)
        x = np.zeros(4)
        x[0] = 0.01  # an initial state the observer does not know; its feedback exceeds the limits
        xc = np.zeros(ctrl.nc)
        S = np.asarray(surf.S)
        eps = []
        for _ in range(N):
            e_y = model.C @ x
            xi = (sc.T_z @ x)[:2]
            xi_hat = xc - ctrl.L @ (S @ e_y)  # w = ξ̂ + Lσ
            eps.append(np.linalg.norm(xi - xi_hat))
            u_cmd = ctrl.Ck @ xc + ctrl.Dk @ e_y  # target 0, no feed-forward: the limits clip the feedback
            u_app = act(u_cmd)
            xc = ctrl.Ak @ xc + ctrl.Bk @ e_y + (ctrl.Baw @ (u_app - u_cmd) if aw else 0.0)
            x = model.A @ x + model.B @ u_app
        errs[aw] = np.array(eps)
    scale = max(errs[True][0], 1e-12)
    assert np.max(errs[True][2:]) < 1e-9 * scale
    assert np.max(errs[False][2:]) > 1e-3 * scale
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
