"""LMI analysis, the sound box cover and the certified margins (methods.md §2.1, §2.2, §2.8)."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from studio.discretize import zoh
from studio.lmi import analysis
from studio.lmi.analysis import MatrixSet, best_rate, lyapunov_lmi, parameter_margin
from studio.lmi.cover import Box, affine_lift, cover_box, grid_cells, interval_eval, rational_identity
from studio.loop import closed_loop_matrix

PROBLEMS = sorted(Path(__file__).resolve().parents[1].joinpath("problems").glob("*.toml"))

A1 = np.array([[-0.517, -0.929], [-0.457, 0.03]])
A2 = np.array([[-0.89, -0.084], [-0.477, -0.28]])


def segment_radius(n=4001):
    return max(max(abs(np.linalg.eigvals((1 - a) * A1 + a * A2))) for a in np.linspace(0, 1, n))


def test_two_vertex_case_pdlf_tight_where_qs_fails():
    """methods.md §2.2: QS best rate ≈ 1.0185 (fails), PDLF ≈ 0.98083 = true max radius on the segment."""
    true = segment_radius()
    qs = best_rate([A1, A2], method="qs", tol=1e-6)
    pd = best_rate([A1, A2], method="pdlf", tol=1e-6)
    assert qs.rate == pytest.approx(1.0185, abs=2e-4)
    assert not lyapunov_lmi([A1, A2], 1.0, method="qs").feasible
    assert pd.rate == pytest.approx(0.98083, abs=2e-5)
    assert true <= pd.rate <= true + 1e-5  # sound and tight
    # second way: the PDLF certificate re-checked by hand with P(α) = Σ α_i P_i along the segment
    res = pd.result
    for a in np.linspace(0, 1, 11):
        A = ((1 - a) * A1 + a * A2) / pd.rate
        P = (1 - a) * res.P[0] + a * res.P[1]
        M = np.block([[P, A @ res.G], [res.G.T @ A.T, res.G + res.G.T - P]])
        assert np.linalg.eigvalsh(0.5 * (M + M.T))[0] > 0


def test_optimal_inaccurate_is_never_a_proof(monkeypatch):
    real = analysis.solve

    def fake(problem):
        rec = real(problem)
        return analysis.SolveRecord("optimal_inaccurate", False, rec.compile_time, rec.solve_time, rec.total_time)

    monkeypatch.setattr(analysis, "solve", fake)
    analysis._CACHE.clear()
    res = lyapunov_lmi([A1, A2], 1.5, method="pdlf")
    assert not res.feasible and "optimal_inaccurate" in res.reason
    assert best_rate([A1, A2], method="pdlf").rate is None
    analysis._CACHE.clear()


def test_numpy_recheck_rejects_a_violated_remainder():
    """A feasible vertex LMI does not cover a remainder radius larger than its margin."""
    ms = MatrixSet([A1, A2], delta=[0.0])
    ok = lyapunov_lmi(ms, 0.99, method="pdlf")
    assert ok.feasible
    big = MatrixSet([A1, A2], delta=[0.5])
    assert not lyapunov_lmi(big, 0.99, method="pdlf").feasible
    assert analysis.recheck("pdlf", big, 0.99, ok.P, ok.G).min() < 0


def test_parameter_margin_on_an_affine_family():
    """γ* of A(γ) = A0 + γ E with a known stability boundary (second way: eigenvalues)."""
    A0 = np.array([[0.5, 0.2], [0.0, 0.4]])
    E = np.array([[0.25, 0.0], [0.0, 0.0]])
    # vertices A0 ± γE; spectral radius hits 1 at γ = 2 (0.5 + 0.25 γ)
    mr = parameter_margin(lambda g: MatrixSet([A0 - g * E, A0 + g * E]), rate=1.0, method="pdlf", gamma_max=4.0,
                          tol=1e-3)
    assert mr.gamma == pytest.approx(2.0, rel=5e-3) and mr.gamma < 2.0


def test_interval_eval_encloses_samples():
    x = ca.SX.sym("x", 3)
    f = ca.Function("f", [x], [ca.vertcat(x[0] / x[1] - x[2] ** 2, ca.sqrt(x[1]) * x[0], (x[0] + x[2]) ** 3)])
    lo = np.array([[1.0, 2.0, -1.0], [0.5, 1.0, 0.1]])
    hi = np.array([[2.0, 3.0, 0.5], [0.6, 1.5, 0.2]])
    L, H = interval_eval(f, lo, hi)
    rng = np.random.default_rng(0)
    for k in range(2):
        pts = lo[k] + rng.random((500, 3)) * (hi[k] - lo[k])
        vals = np.array(f.map(500)(pts.T)).T
        assert (vals >= L[k] - 1e-12).all() and (vals <= H[k] + 1e-12).all()


def test_rational_identity_is_exact():
    x = ca.SX.sym("x", 2)
    box = Box(("a", "b"), [1.0, 2.0], [2.0, 3.0], [1.0, 2.0])
    yes = ca.Function("y", [x], [x[0] / x[1] - (x[0] + x[1]) / x[1] + 1])
    no = ca.Function("n", [x], [x[0] / x[1] - (x[0] + x[1]) / x[1] + 1 + 1e-9 * x[0]])
    assert rational_identity(yes, box)[0]
    assert not rational_identity(no, box)[0]


@pytest.fixture(scope="module")
def quarter_car():
    from studio.lmi.certify import box_of_problem
    from studio.pipeline import make_design, model_plants, symbolic_plant
    from studio.problem import load_problem

    pr = load_problem(Path(__file__).resolve().parents[1] / "problems" / "quarter_car_paper.toml")
    sp = symbolic_plant(pr)
    model, _ = model_plants(pr, sp)
    return pr, sp, make_design(pr, model), box_of_problem(pr, sp)


def test_affine_lift_is_exact_and_covers_the_box(quarter_car):
    pr, sp, _, box = quarter_car
    lift = affine_lift(sp, box, pr.ts)
    assert len(lift.basis) == 5
    rng = np.random.default_rng(1)
    for th in box.lo + rng.random((50, box.d)) * box.widths:
        Ac, Bc, C = sp.matrices(box.params(th))
        ph = lift.phi(th)
        assert (ph >= lift.box.lo - 1e-12).all() and (ph <= lift.box.hi + 1e-12).all()
        A2_, B2_, C2_ = lift.matrices(ph)
        assert np.allclose(A2_, Ac, rtol=1e-12, atol=1e-9) and np.allclose(B2_, Bc) and np.allclose(C2_, C)


@pytest.mark.parametrize("kind", ["smc", "smc_de"])
def test_cover_remainder_bounds_the_true_interpolation_error(quarter_car, kind):
    """Sampled points of the φ-box: |A(φ) - Σ α_i A(φ_i)| <= δ_cell in certificate coordinates."""
    pr, sp, des, box = quarter_car
    K = des.controllers[kind]
    b = box.scaled(0.5)
    cov = cover_box(sp, pr.ts, b, K, closed_loop=closed_loop_matrix, counts=[2, 2, 3, 2, 2])
    nodes, cells, clo, chi = grid_cells(cov.lift.box, cov.counts)
    T, V = cov.scaling, cov.basis
    rng = np.random.default_rng(2)
    worst = 0.0
    for c in range(len(cells)):
        for _ in range(15):
            u = rng.random(len(clo[c]))
            ph = clo[c] + u * (chi[c] - clo[c])
            Ac, Bc, C = cov.lift.matrices(ph)
            Ad, Bd = zoh(Ac, Bc, pr.ts)
            M = V.T @ (T[:, None] * closed_loop_matrix(Ad, Bd, C, K) / T[None, :]) @ V
            interp = np.zeros_like(M)
            for idx in cells[c]:
                w = np.prod([u[j] if nodes[idx][j] > clo[c][j] + 1e-12 * abs(clo[c][j]) else 1 - u[j]
                             for j in range(len(u))])
                interp += w * cov.matrices[idx]
            worst = max(worst, np.linalg.norm(M - interp, 2) / cov.delta[c])
    assert 0 < worst <= 1.0


def _problems_with_box():
    from studio.problem import load_problem

    out = []
    for path in PROBLEMS:
        pr = load_problem(path)
        if pr.box:
            out.append(path)
    return out


@pytest.mark.parametrize("path", _problems_with_box(), ids=lambda p: p.stem)
def test_certified_claims_never_below_dense_grid_spectral_radius(path):
    """Every proven (rate, γ) claim dominates the spectral radius on a dense grid of the box scaled by γ."""
    import itertools

    from studio.lmi.certify import box_of_problem, certify_controller
    from studio.pipeline import make_design, model_plants, symbolic_plant
    from studio.problem import load_problem

    pr = load_problem(path)
    sp = symbolic_plant(pr)
    model, _ = model_plants(pr, sp)
    des = make_design(pr, model)
    if des is None:  # feed-forward only: no feedback loop, nothing is claimed
        from studio.lmi.certify import certify_problem

        assert certify_problem(pr)["controllers"] == {}
        return
    box = box_of_problem(pr, sp)
    n_claims = 0
    for kind in ("smc", "smc_de"):
        if kind not in des.controllers:
            continue
        K = des.controllers[kind]
        entry = certify_controller(sp, pr.ts, box, K, gamma_tol=0.1)
        for proof in entry["proofs"]:
            n_claims += 1
            g, rate = proof["gamma"], proof["rate"]
            deflated = len(proof["transform"]["deflated"]) and len(proof["transform"]["deflated"][0])
            b = box.scaled(g)
            axes = [np.linspace(lo, hi, 4) for lo, hi in zip(b.lo, b.hi)]
            worst = 0.0
            for th in itertools.product(*axes):
                Ac, Bc, C = sp.matrices(b.params(th))
                Ad, Bd = zoh(Ac, Bc, pr.ts)
                lam = np.linalg.eigvals(closed_loop_matrix(Ad, Bd, C, K))
                if deflated:  # the claim is about the complement of the proven z = 1 mode
                    lam = np.delete(lam, np.argmin(abs(lam - 1.0)))
                worst = max(worst, float(abs(lam).max()))
            assert worst < rate, (kind, g, worst, rate)
        if entry["rate"] is None and entry["complement_rate"] is None:
            assert entry["why_no_rate"]
    assert n_claims >= 1
