"""LMI analysis, the sound box cover, certified margins and LMI synthesis (methods.md §2, §3.2, §3.3)."""

from __future__ import annotations

import itertools
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from studio.box import Box, grid_cells
from studio.cover import affine_lift, cover_box, rational_identity
from studio.discretize import zoh
from studio.lmi import analysis
from studio.lmi.analysis import MatrixSet, best_rate, lyapunov_lmi, parameter_margin
from studio.lmi.certify import drop_unit_eigenvalues
from studio.loop import closed_loop_matrix
from studio.symbolic import interval_eval

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = sorted(ROOT.joinpath("problems").glob("*.toml"))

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


def _structured_pair(scale):
    """The two-vertex set with an entrywise-bounded remainder in the first row (U = e_1, V = I)."""
    D = np.array([[[scale, scale]]])  # one cell, nu = 1, nv = 2
    return MatrixSet([A1 * 0.9, A2 * 0.9], entries=D, U=np.array([[1.0], [0.0]]), V=np.eye(2))


@pytest.mark.parametrize("method", ["pdlf", "qs"])
def test_structured_remainder_lmi_is_sound(method):
    """A proof with entry bounds D holds for every Θ with |Θ| <= D (second way: sampled eigenvalues)."""
    ms = _structured_pair(0.01)
    res = lyapunov_lmi(ms, 1.0, method=method)
    assert res.feasible, res.reason
    rr = best_rate(ms, method=method, tol=1e-4, rate_max=1.0)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(400):
        a = rng.random()
        theta = rng.uniform(-0.01, 0.01, size=(1, 2))
        A = (1 - a) * ms.matrices[0] + a * ms.matrices[1] + ms.U @ theta @ ms.V
        worst = max(worst, max(abs(np.linalg.eigvals(A))))
    assert worst < rr.rate <= 1.0
    # a bound far beyond what the margin allows is not certified, and an edited multiplier fails the re-check
    assert not lyapunov_lmi(_structured_pair(0.5), 1.0, method=method).feasible
    bad_ell = np.array(res.ell) * 0.0
    assert analysis.recheck(method, ms, 1.0, res.P, res.G, bad_ell, res.lam).min() < analysis.CHECK_TOL


def test_optimal_inaccurate_is_never_a_proof(monkeypatch):
    real = analysis.solve

    def fake(problem):
        rec = real(problem)
        return analysis.SolveRecord("optimal_inaccurate", False, rec.compile_time, rec.solve_time, rec.total_time)

    monkeypatch.setattr(analysis, "solve", fake)
    res = lyapunov_lmi([A1, A2], 1.5, method="pdlf")
    assert not res.feasible and "optimal_inaccurate" in res.reason
    assert best_rate([A1, A2], method="pdlf").rate is None
    assert not lyapunov_lmi(_structured_pair(0.01), 1.0, method="pdlf").feasible  # structured path too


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
    from studio.pipeline import box_of, design_of, plant_of, plants_of
    from studio.problem import load_problem

    pr = load_problem(ROOT / "problems" / "quarter_car_paper.toml")
    sp = plant_of(pr)
    model, _ = plants_of(pr, sp)
    return pr, sp, model, design_of(pr, model), box_of(pr, sp)


def test_affine_lift_is_exact_and_covers_the_box(quarter_car):
    pr, sp, _, _, box = quarter_car
    lift = affine_lift(sp, box, pr.ts)
    assert len(lift.basis) == 5
    rng = np.random.default_rng(1)
    for th in box.lo + rng.random((50, box.d)) * box.widths:
        Ac, Bc, C = sp.matrices(box.params(th))
        ph = lift.phi(th)
        assert (ph >= lift.box.lo - 1e-12).all() and (ph <= lift.box.hi + 1e-12).all()
        A2_, B2_, C2_ = lift.matrices(ph)
        assert np.allclose(A2_, Ac, rtol=1e-12, atol=1e-9) and np.allclose(B2_, Bc) and np.allclose(C2_, C)


@pytest.mark.parametrize("kind,counts", [("smc", [2, 2, 2, 2, 2]), ("smc_de", [2, 2, 2, 3, 2]),
                                         ("smc_seo", [2, 2, 2, 2, 2])])
def test_entry_bounds_dominate_the_true_interpolation_error(quarter_car, kind, counts):
    """Sampled points of every cell: |A_cl(φ) - Σ α_i A_cl(φ_i)| <= the entry bound, entry by entry, and
    the bound is not vacuous (within a factor 30 of the worst sampled error on the dominant entries)."""
    pr, sp, _, des, box = quarter_car
    K = des.controllers[kind]
    cov = cover_box(sp, pr.ts, box, K, closed_loop=closed_loop_matrix, counts=counts)
    nodes, cells, clo, chi = grid_cells(cov.lift.box, cov.counts)
    n = cov.lift.n
    rng = np.random.default_rng(2)
    worst = np.zeros_like(cov.entries)
    for c in range(len(cells)):
        for _ in range(40):
            u = rng.random(len(clo[c]))
            ph = clo[c] + u * (chi[c] - clo[c])
            Ac, Bc, C = cov.lift.matrices(ph)
            Ad, Bd = zoh(Ac, Bc, pr.ts)
            M = closed_loop_matrix(Ad, Bd, C, K)
            interp = np.zeros_like(M)
            for idx in cells[c]:
                w = np.prod([u[j] if nodes[idx][j] > clo[c][j] + 1e-12 * abs(clo[c][j]) else 1 - u[j]
                             for j in range(len(u))])
                interp += w * cov.full_matrices[idx]
            err = np.abs(M - interp)
            assert err[n:].max(initial=0.0) < 1e-9 * max(1.0, np.abs(M).max())  # controller rows: exact
            worst[c] = np.maximum(worst[c], err[:n])
    assert (worst <= cov.entries).all()
    big = cov.entries > 0.1 * cov.entries.max()
    assert (cov.entries[big] / np.maximum(worst[big], 1e-300)).min() < 30


def _problems_with_box():
    from studio.problem import load_problem

    # the four-poster's certificate takes minutes (a 26-state loop over its box), the payload half car's too (a
    # 5-parameter box, the gamma search), the servo quarter car's 3 min (a 128-node cover, no law certified) and
    # the two-post half car's about 50 s: slow tests (./run tests -m slow), to keep the default run short
    slow = ("full_car_four_poster", "half_car_payload", "quarter_car_servo", "half_car_two_post")
    return [pytest.param(path, marks=pytest.mark.slow) if path.stem in slow
            else path
            for path in PROBLEMS if load_problem(path).box]


_CERTIFIED: dict = {}


def _loop_key(sp, Ts, box, K):
    """The closed loop at the box corners (rounded) and the box: equal keys mean the same certificate."""
    mats = []
    for th in (box.lo, box.hi, box.nominal):
        Ac, Bc, C = sp.matrices(box.params(th))
        Ad, Bd = zoh(Ac, Bc, Ts)
        mats.append(np.round(closed_loop_matrix(Ad, Bd, C, K), 12))
    return (K.kind, np.array(mats).tobytes(), tuple(box.lo), tuple(box.hi), tuple(box.nominal), Ts)


def _dense_worst(sp, Ts, box, K, deflated, k=4):
    worst = 0.0
    axes = [np.linspace(lo, hi, k) for lo, hi in zip(box.lo, box.hi)]
    for th in itertools.product(*axes):
        Ac, Bc, C = sp.matrices(box.params(th))
        Ad, Bd = zoh(Ac, Bc, Ts)
        lam = np.linalg.eigvals(closed_loop_matrix(Ad, Bd, C, K))
        # the claim is about the complement of the proven z = 1 directions (one per deflated column)
        lam = drop_unit_eigenvalues(lam, deflated)
        worst = max(worst, float(abs(lam).max()))
    return worst


@pytest.mark.parametrize("path", _problems_with_box(), ids=lambda p: getattr(p, "stem", None))
def test_certified_claims_never_below_dense_grid_spectral_radius(path):
    """Every proven (rate, γ) claim dominates the spectral radius on a dense grid (4^5 points) of the box
    scaled by γ. Non-vacuous: each problem has at least one claim, and where the full box gives no rate the
    claim on the γ*-scaled box is the one checked."""
    from studio.lmi.certify import certify_controller
    from studio.pipeline import box_of, design_of, plant_of, plants_of
    from studio.problem import load_problem

    pr = load_problem(path)
    sp = plant_of(pr)
    model, _ = plants_of(pr, sp)
    des = design_of(pr, model)
    if des is None:  # feed-forward only: no feedback loop, nothing to certify (bad input, exit 2)
        from studio.errors import ProblemError
        from studio.pipeline import certify as certify_problem

        with pytest.raises(ProblemError, match="nothing to certify"):
            certify_problem(pr)
        return
    box = box_of(pr, sp)
    n_claims = 0
    for kind in ("smc", "smc_de"):
        if kind not in des.controllers:
            continue
        K = des.controllers[kind]
        key = _loop_key(sp, pr.ts, box, K)
        if key not in _CERTIFIED:  # several problem files share plant, box and design: certify once
            _CERTIFIED[key] = certify_controller(sp, pr.ts, box, K, gamma_tol=0.2, gamma_max=1.3)
        entry = _CERTIFIED[key]
        for proof in entry["proofs"]:
            n_claims += 1
            g, rate = proof["gamma"], proof["rate"]
            deflated = len(proof["transform"]["deflated"]) and len(proof["transform"]["deflated"][0])  # columns
            worst = _dense_worst(sp, pr.ts, box.scaled(g), K, deflated)
            assert worst < rate, (kind, g, worst, rate)
        if entry["rate"] is None and entry["complement_rate"] is None:
            assert entry["why_no_rate"] and (entry["gamma"] is None or entry["gamma"] < 1)
    assert n_claims >= 1


def test_certified_smc_rate_on_the_whole_paper_box(quarter_car):
    """The direct law (19) of the problem file is strictly certified on the whole box: ρ* < 1, between the
    largest node radius and 1, and the remainder, not the nodes, decides how close to them."""
    from studio.lmi.certify import certify_controller

    pr, sp, _, des, box = quarter_car
    e = certify_controller(sp, pr.ts, box, des.controllers["smc"], find_gamma=False)
    assert e["strict"] and e["rate"] is not None
    assert e["nodes"]["max_spectral_radius"] < e["rate"] < 1.0
    assert e["physical"]["max_spectral_radius"] < e["rate"]


# ------------------------------------------------------------------------------------------ synthesis


def _polytope_sof_example(seed=4):
    """A 4-vertex polytope of order 4 with m = 2 inputs and p - m = 2 measured states (methods.md §2.4 [V]):
    a nominal pair made unstable around a known stabilising K0, plus small vertex perturbations."""
    rng = np.random.default_rng(seed)
    nx, m, q = 4, 2, 2
    B0 = rng.standard_normal((nx, m))
    K0 = rng.standard_normal((m, q))
    Ct = np.hstack([np.zeros((q, nx - q)), np.eye(q)])
    Q, _ = np.linalg.qr(rng.standard_normal((nx, nx)))
    Ades = Q @ np.diag([0.5, -0.4, 0.3, 0.2]) @ Q.T
    A0 = Ades - B0 @ K0 @ Ct
    As = [A0 + 0.02 * rng.standard_normal((nx, nx)) for _ in range(4)]
    Bs = [B0 + 0.02 * rng.standard_normal((nx, m)) for _ in range(4)]
    return As, Bs, q


def test_sof_structured_slack_lmi_known_example():
    from studio.lmi.synthesis import sof_structured_slack

    As, Bs, q = _polytope_sof_example()
    assert max(max(abs(np.linalg.eigvals(A))) for A in As) > 1.0  # open loop unstable
    res = sof_structured_slack(As, Bs, q, center=0.0, radius=0.9)
    assert res["feasible"] and res["status"] == "optimal"
    Ct = np.hstack([np.zeros((q, 4 - q)), np.eye(q)])
    radii = [max(abs(np.linalg.eigvals(A + B @ res["K"] @ Ct))) for A, B in zip(As, Bs)]
    assert max(radii) < 0.9
    # second way: a PDLF certificate of the four closed loops (and of their hull) at rate 0.9
    assert lyapunov_lmi([A + B @ res["K"] @ Ct for A, B in zip(As, Bs)], 0.9, method="pdlf").feasible


def test_robust_observer_gain_lmi_our_sign_convention():
    """methods.md §3.2 with the error dynamics A_ξξ + L A_σξ (studio.smc.observer_gain convention)."""
    from studio.lmi.synthesis import robust_observer_gain

    rng = np.random.default_rng(5)
    Axx0 = np.array([[1.0, 0.1], [0.0, 0.9]])
    Asx0 = np.array([[1.0, 0.3]])
    Axx = [Axx0 + 0.02 * rng.standard_normal((2, 2)) for _ in range(4)]
    Asx = [Asx0 + 0.02 * rng.standard_normal((1, 2)) for _ in range(4)]
    res = robust_observer_gain(Axx, Asx, center=0.0, radius=0.5)
    assert res["feasible"]
    radii = [max(abs(np.linalg.eigvals(A + res["L"] @ B))) for A, B in zip(Axx, Asx)]
    assert max(radii) < 0.5
    # the opposite sign is not what was designed
    assert max(max(abs(np.linalg.eigvals(A - res["L"] @ B))) for A, B in zip(Axx, Asx)) > 0.5


@pytest.mark.parametrize("kind", ["smc", "smc_de"])
def test_synthesised_margin_at_least_hand_picked(quarter_car, kind):
    """The LMI-synthesised design's certified margin on the whole box is at least the paper's hand-picked
    one's (strict rate, else complement rate, else γ*), and its proof is an ordinary certificate entry."""
    from studio.lmi.synthesis import _margin_key, compare_designs

    pr, sp, model, des, box = quarter_car
    out = compare_designs(sp, pr.ts, pr.params_model, model, des, box, kind, baseline={"strict": False},
                          find_gamma=False,
                          n_certify=1)
    hand, syn = out["hand_picked"], out["synthesised"]
    assert "controller" in syn and syn["proofs"], syn
    assert _margin_key(syn) >= _margin_key(hand)
    if kind == "smc":
        assert syn["strict"] and hand["strict"] and syn["rate"] < hand["rate"] < 1.0
    else:
        assert syn["complement_rate"] is not None and syn["unit_circle_mode"]


# ----------------------------------------------------------------------------- fast paths of the searches


def _random_structured(rng, N=5, n=3, nu=2, nv=3):
    mats = 0.6 * rng.standard_normal((N, n, n)) / np.sqrt(n)
    return MatrixSet(mats, entries=rng.uniform(0, 0.05, (1, nu, nv)), U=rng.standard_normal((n, nu)),
                     V=rng.standard_normal((nv, n)))


@pytest.mark.parametrize("method", ["pdlf", "qs"])
def test_batched_recheck_equals_node_by_node_and_the_checker(method):
    """The batched re-check against (1) the node-by-node structured_blocks and (2) the certificate checker's
    own, independent implementation of the same LMIs."""
    from studio.certificate.recheck import _structured_slack

    rng = np.random.default_rng(7)
    ms = _random_structured(rng)
    N, n = ms.size, ms.n
    nu, nv = ms.U.shape[1], ms.V.shape[0]
    P = [0.5 * (X + X.T) + 3 * np.eye(n) for X in rng.standard_normal((N if method == "pdlf" else 1, n, n))]
    G = rng.standard_normal((n, n)) + 2 * np.eye(n) if method == "pdlf" else None
    ell, lam = rng.uniform(0.1, 2, (N, nu)), rng.uniform(0.1, 2, (N, nv))
    batch = analysis.recheck(method, ms, 0.9, P, G, ell, lam)
    D = ms.node_entries
    for i in range(N):
        Pi = P[0] if method == "qs" else P[i]
        big, side = analysis.structured_blocks(method, ms.matrices[i], 0.9, Pi, G, ms.U, ms.V, D[i], ell[i], lam[i])
        one = np.linalg.eigvalsh(big)[0] if np.linalg.eigvalsh(side)[0] >= 0 else -np.inf
        lo, side_lo = _structured_slack(method, ms.matrices[i], 0.9, Pi, G, ms.U, ms.V, D[i], ell[i], lam[i])
        assert batch[i] == pytest.approx(one, rel=1e-10, abs=1e-12)
        assert batch[i] == (-np.inf if side_lo < 0 else pytest.approx(lo, rel=1e-10, abs=1e-12))


@pytest.mark.parametrize("method", ["pdlf", "qs"])
def test_unit_scaled_multipliers_solve_the_same_lmi(method):
    """scaling='unit' only changes the units of the multipliers: both scalings prove the structured pair,
    their solutions pass the re-check on the unscaled set, and both rates dominate sampled eigenvalues."""
    d = 0.0004  # |U Θ V| up to 8 d 3 ~ 0.01, as in _structured_pair, with badly scaled maps
    ms = MatrixSet(_structured_pair(0.01).matrices, entries=[[[d, d]]], U=np.array([[8.0], [0.0]]),
                   V=np.diag([0.125, 3.0]))
    rates = {}
    for scaling in ("none", "unit"):
        res = lyapunov_lmi(ms, 1.0, method=method, scaling=scaling)
        assert res.feasible, (scaling, res.reason)
        assert analysis.recheck(method, ms, 1.0, res.P, res.G, res.ell, res.lam).min() >= analysis.CHECK_TOL
        from studio.lmi.certify import best_certified_rate

        rates[scaling] = best_certified_rate(ms, method=method, tol=1e-4)["rate"]
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(300):
        a = rng.random()
        theta = rng.uniform(-d, d, size=(1, 2))
        A = (1 - a) * ms.matrices[0] + a * ms.matrices[1] + ms.U @ theta @ ms.V
        worst = max(worst, max(abs(np.linalg.eigvals(A))))
    assert worst < min(rates.values())
    with pytest.raises(analysis.ProblemError, match="scaling"):
        lyapunov_lmi(ms, 1.0, scaling="bad")


def test_bad_method_and_rate_are_studio_errors(quarter_car):
    from studio.errors import ProblemError
    from studio.lmi.certify import certify_controller, certify_controllers

    with pytest.raises(ProblemError, match="unknown LMI method 'lmi'.*pdlf"):
        lyapunov_lmi([A1, A2], 1.0, method="lmi")
    with pytest.raises(ProblemError, match="rate must be a finite number > 0"):
        lyapunov_lmi([A1, A2], 0.0)
    with pytest.raises(ProblemError, match="unknown LMI method"):
        analysis.lmi_blocks("xx", [A1], 1.0, [np.eye(2)])
    with pytest.raises(ProblemError, match="unknown LMI method"):
        analysis.recheck("xx", MatrixSet([A1]), 1.0, [np.eye(2)])
    pr, sp, _, des, box = quarter_car
    with pytest.raises(ProblemError, match="unknown LMI method"):
        certify_controller(sp, pr.ts, box, des.controllers["smc"], method="sos")
    with pytest.raises(ProblemError, match="workers must be a positive integer"):
        certify_controllers(sp, pr.ts, box, des.controllers, workers=0)


def test_certify_does_not_import_synthesis():
    """synthesis may use certify, never the reverse (no import at module or function level)."""
    import ast

    tree = ast.parse((ROOT / "studio" / "lmi" / "certify.py").read_text())
    names = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    names += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not [m for m in names if "synthesis" in m]


def test_coordinate_map_and_transfer_between_covers(quarter_car):
    """Two covers of the same box in different certificate coordinates (with and without the Lyapunov
    coordinates R): the map S of _coordinate_map takes one set of node matrices exactly into the other, and a
    proof moved by _transfer passes the re-check of the other cover (second way: the certificate checker's
    own slack function at every node)."""
    from studio.certificate.recheck import _structured_slack
    from studio.lmi.certify import PUSH_TOL, _coordinate_map, _transfer

    pr, sp, _, des, box = quarter_car
    K = des.controllers["smc_de"]
    c1 = cover_box(sp, pr.ts, box.scaled(0.5), K, closed_loop=closed_loop_matrix)
    c2 = cover_box(sp, pr.ts, box.scaled(0.5), K, closed_loop=closed_loop_matrix, conditioning=False)
    assert c1.deflated.shape[1] == 1 and not np.allclose(c1.lyapunov_transform, c2.lyapunov_transform)
    S = _coordinate_map(c1, c2)
    for A1_, A2_ in zip(c1.matrices, c2.matrices):
        assert np.allclose(A1_, S @ A2_ @ np.linalg.inv(S), atol=1e-9 * max(1, np.abs(A1_).max()))
    ms1, ms2 = c1.matrix_set(), c2.matrix_set()
    res = lyapunov_lmi(ms1, 1.0)
    assert res.feasible
    moved = _transfer(res, c1, c2, ms2)
    assert moved is not None and moved.slack.min() >= PUSH_TOL
    D = ms2.node_entries
    for i in range(ms2.size):
        lo, side = _structured_slack("pdlf", ms2.matrices[i], 1.0, moved.P[i], moved.G, ms2.U, ms2.V, D[i],
                                     moved.ell[i], moved.lam[i])
        assert lo >= analysis.CHECK_TOL and side >= 0


def test_screening_radius_equals_the_cover(quarter_car):
    """node_radius (closed loops at the phi-box corners, z = 1 left out) against the certificate matrices of
    the cover (deflated, scaled, Lyapunov coordinates): the same spectral radius, computed two ways."""
    from studio.lmi.synthesis import node_radius, vertex_plants

    pr, sp, _, des, box = quarter_car
    lift = affine_lift(sp, box, pr.ts)
    plants = vertex_plants(lift, pr.ts)
    for kind, K in des.controllers.items():
        cov = cover_box(sp, pr.ts, box, K, closed_loop=closed_loop_matrix, lift=lift)
        assert node_radius(plants, K) == pytest.approx(float(cov.matrix_set().spectral_radii().max()), abs=1e-9), kind


def test_parallel_certification_equals_serial(quarter_car):
    """certify_controllers in two worker processes returns exactly the entries of the serial run (the
    solver is deterministic), in the order given, and reports progress from the workers."""
    from studio.lmi.certify import certify_controllers

    pr, sp, _, des, box = quarter_car
    ctrls = {"smc_de": des.controllers["smc_de"], "smc": des.controllers["smc"]}
    msgs = []
    par = certify_controllers(sp, pr.ts, box, ctrls, workers=2, progress=msgs.append, find_gamma=False)
    ser = certify_controllers(sp, pr.ts, box, ctrls, workers=1, find_gamma=False)
    assert list(par) == list(ctrls)
    for name in ctrls:
        assert par[name]["rate"] == ser[name]["rate"] and par[name]["strict"] == ser[name]["strict"]
        assert [p["P"] for p in par[name]["proofs"]] == [p["P"] for p in ser[name]["proofs"]]
    assert par["smc"]["strict"] and par["smc"]["rate"] < 1
    assert any(m.startswith("smc: ") for m in msgs) and any(m.startswith("smc_de: ") for m in msgs)


def test_follower_races_its_leader_in_parallel_and_serially(quarter_car):
    """A controller waiting for another (``after``) gets the options its leader's entry gives: here the
    leader's certified rate as the rate to beat, which a copy of the leader cannot beat strictly, so its
    search stops at that one solve; two workers and one give the same entries."""
    from studio.lmi.certify import certify_controllers

    pr, sp, _, des, box = quarter_car
    K = des.controllers["smc"]
    ctrls = {"copy": K, "lead": K, "other": des.controllers["smc_de"]}
    seen = []

    def race(e):
        seen.append(e["rate"])
        return {"rate_target": float(e["rate"]) * (1 - 1e-6), "target_strict": True}

    after = {"copy": ("lead", race)}
    par = certify_controllers(sp, pr.ts, box, ctrls, workers=2, after=after, find_gamma=False)
    ser = certify_controllers(sp, pr.ts, box, ctrls, workers=1, after=after, find_gamma=False)
    assert list(par) == list(ser) == list(ctrls)
    assert seen and seen[0] == par["lead"]["rate"] < 1
    for res in (par, ser):
        target = res["lead"]["rate"] * (1 - 1e-6)
        # the copy cannot beat its own rate: the search answers "loses" after one solve at the target
        assert res["lead"]["strict"] and (res["copy"]["rate"] is None or res["copy"]["rate"] > target)
        assert res["copy"]["rate_search"]["n_solves"] < res["lead"]["rate_search"]["n_solves"]
    for name in ctrls:
        assert par[name]["rate"] == ser[name]["rate"] and par[name].get("why_no_rate") == ser[name].get("why_no_rate")
    with pytest.raises(ValueError, match="not a leading controller"):
        certify_controllers(sp, pr.ts, box, ctrls, workers=1, after={"copy": ("nobody", race)})


def test_synthesis_without_a_feasible_lmi_raises_infeasible(quarter_car):
    """A surface disk far too small for the box: no LMI design, an InfeasibleError that says what to change."""
    from studio.discretize import discretize
    from studio.errors import InfeasibleError
    from studio.lmi.synthesis import synthesize_design

    pr, sp, _, _, box = quarter_car
    nominal = discretize(sp, dict(pr.params_model), pr.ts)
    with pytest.raises(InfeasibleError, match="feasible for 0 of 1 .*to make it feasible"):
        synthesize_design(sp, pr.ts, box, "smc", nominal=nominal, search={"surface_disks": ((0.0, 0.01),)})


def test_gamma_proof_carried_without_solver_passes_the_checker(quarter_car):
    """The gamma search moves solver solutions up in gamma in NumPy (_transfer): such a proof records the
    gamma the solver saw, and the solver-free checker of studio.certificate accepts it on its own cover;
    second way: the spectral radius on a dense grid of the gamma-scaled box stays below 1."""
    from studio.certificate import issue
    from studio.lmi.certify import certify_controller, controller_record
    from studio.pipeline import check

    pr, sp, _, des, box = quarter_car
    K = des.controllers["smc_de"]
    e = certify_controller(sp, pr.ts, box, K)
    (proof,) = e["proofs"]
    assert proof["gamma"] == e["gamma"] and proof["solver"]["solved_gamma"] <= proof["gamma"]
    assert e["gamma_search"]["upper"] is None or e["gamma"] < e["gamma_search"]["upper"]
    e["controller"] = controller_record(K)
    e["design"] = {"name": "pole_placement", "source": "the problem file's [controller] section"}
    res = check(issue({"problem": pr.name, "problem_file": str(pr.path), "problem_hash": pr.file_hash, "ts": pr.ts,
                       "box": box.to_dict(), "controllers": {"smc_de": e}}))
    assert res.valid, res.summary()
    assert _dense_worst(sp, pr.ts, box.scaled(e["gamma"]), K, deflated=True, k=3) < 1.0
