"""Deflation of k >= 1 invariant z = 1 directions (one per drive on a multi-post rig): studio.cover step 4, its
re-derivation by the solver-free checker (studio.certificate), and the certified claims, each cross-checked a
second way (analytic offset directions, eigen-decompositions of studio.loop's closed loop on dense grids).

Two cases: a synthetic two-post plant whose exact lift proves both offsets on the whole phi-box (stored data
suffice), and the half car of problems/half_car_two_post.toml, where the lift's ratios vary independently
and its decimals (a_f = 1.1, ...) are folded into doubles, so the offsets are proven on the physical box from
the problem's plant.
"""

from __future__ import annotations

import copy
import functools
import itertools
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from studio.box import Box
from studio.certificate import check, issue
from studio.discretize import zoh
from studio.loop import closed_loop_matrix
from studio.pipeline import check as check_against_problem

ROOT = Path(__file__).resolve().parents[1]
HALF = ROOT / "problems" / "half_car_two_post.toml"


def _whats(res, label=None) -> str:
    return " | ".join(f.what for f in res.failures if label is None or f.controller == label)


# ------------------------------------------------------------------------------------ synthetic two posts


def _two_posts():
    """Two masses on tyre springs to two posts, coupled by a damper, velocity outputs; an integrator per
    channel (``Ak = I``, ``Ck = I``) holds each post offset. Every fixed value is a binary fraction, so the
    exact lift proves the offsets term by term."""
    from studio.plant import plant_from_matrices
    from studio.smc import Controller

    sp = plant_from_matrices(
        name="two_posts", param_names=["c1", "c2", "m1", "m2", "d", "dd"],
        A=[["0", "0", "1", "0"], ["0", "0", "0", "1"], ["-c1/m1", "0", "-(d + dd)/m1", "dd/m1"],
           ["0", "-c2/m2", "dd/m2", "-(d + dd)/m2"]],
        B=[["0", "0"], ["0", "0"], ["c1/m1", "0"], ["0", "c2/m2"]],
        C=[["0", "0", "1", "0"], ["0", "0", "0", "1"]], output_names=["v1", "v2"])
    box = Box(("c1", "c2"), [800.0, 800.0], [1200.0, 1200.0], [1000.0, 1000.0],
              {"m1": 2.0, "m2": 4.0, "d": 4.0, "dd": 2.0})
    Ts = 0.01
    K = Controller(kind="smc_seo", Ak=np.eye(2), Bk=-0.01 * np.eye(2), Ck=np.eye(2), Dk=-0.02 * np.eye(2), Ts=Ts,
                   S=np.eye(2), Phi=np.zeros((2, 2)))
    return sp, box, Ts, K


@pytest.fixture(scope="module")
def two_posts():
    """The synthetic loop, its cover and a certificate of it (stored data only: no problem file)."""
    from studio.cover import cover_box
    from studio.lmi.certify import certify_controller, controller_record

    sp, box, Ts, K = _two_posts()
    cov = cover_box(sp, Ts, box, K, closed_loop=closed_loop_matrix)
    entry = certify_controller(sp, Ts, box, K, find_gamma=False)
    entry["controller"] = controller_record(K)
    cert = issue({"problem": "two_posts", "ts": Ts, "box": box.to_dict(), "controllers": {"smc_seo": entry}})
    return sp, box, Ts, K, cov, cert


def test_rational_basis_takes_one_offset_per_drive():
    """The reduced row echelon form with input pivots recovers the offsets from any basis of their span."""
    from studio.invariance import rational_basis

    w1 = [Fraction(15, 26), Fraction(-5, 13), Fraction(1), Fraction(0), Fraction(1), Fraction(0)]
    w2 = [Fraction(11, 26), Fraction(5, 13), Fraction(0), Fraction(1), Fraction(0), Fraction(1)]
    Wf = np.array([[float(x) for x in w] for w in (w1, w2)]).T
    G = np.random.default_rng(3).normal(size=(2, 2))
    W, why, per_drive = rational_basis(Wf @ G, m=2)
    assert W == [w1, w2] and per_drive and not why
    # no input rank: the pivots fall into the states and the directions are not one per drive
    W, _, per_drive = rational_basis(np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0], [0.0, 0.0]]), m=2)
    assert W is not None and not per_drive
    # an irrational direction has no small rational basis
    W, why, _ = rational_basis(np.array([[1.0, 0.0], [np.sqrt(2.0), 1.0], [1.0, 0.0], [0.0, 1.0]]), m=2)
    assert W is None and "small rational" in why


def test_two_post_lift_deflates_both_offsets(two_posts):
    """Both post offsets are deflated (proven on the whole phi-box through the exact lift); second way: at
    random points of the phi-box the deflated span is invariant for the closed loop built from the lift, and
    the plant parts span exactly the analytic offsets [e_j; e_j] (mass j displaced with post j)."""
    from studio.invariance import plant_parts, prove_invariance

    sp, box, Ts, K, cov, _ = two_posts
    V0, T = np.asarray(cov.deflated), np.asarray(cov.scaling)
    assert V0.shape == (6, 2) and cov.deflated_per_drive
    assert "exactly for every phi and each of 2 directions" in cov.deflation_proof
    rng = np.random.default_rng(0)
    pbox = cov.lift.box
    for phi in pbox.lo + rng.random((20, pbox.d)) * (pbox.hi - pbox.lo):
        Ac, Bc, C = cov.lift.matrices(phi)
        Ad, Bd = zoh(Ac, Bc, Ts)
        A = T[:, None] * closed_loop_matrix(Ad, Bd, C, K) / T[None, :]
        assert np.abs(A @ V0 - V0).max() < 1e-12
    P = plant_parts(cov.lift, V0 / T[:, None], K.Ck, K.Dk)
    offsets = np.array([[1, 0, 0, 0, 1, 0], [0, 1, 0, 0, 0, 1]], dtype=float).T
    coef = np.linalg.lstsq(P, offsets, rcond=None)[0]
    assert np.abs(P @ coef - offsets).max() < 1e-12 and np.linalg.matrix_rank(coef) == 2
    # a direction that is no eigenvector (one offset swapped for another closed-loop direction) is refused
    bad = np.column_stack([V0[:, 0], np.asarray(cov.basis)[:, 0]])
    assert not prove_invariance(cov.lift, bad / T[:, None], K.Ak, K.Ck, K.Dk)[0]


def test_node_radius_drops_every_common_unit_eigenvalue(two_posts):
    """node_radius leaves out both z = 1 eigenvalues at every node: equal to the cover's quotient radius."""
    from studio.lmi.synthesis import node_radius, vertex_plants

    sp, box, Ts, K, cov, _ = two_posts
    plants = vertex_plants(cov.lift, Ts)
    lams = [np.linalg.eigvals(closed_loop_matrix(A, B, C, K)) for A, B, C in plants]
    assert all(np.sum(np.abs(lam - 1) < 1e-9) == 2 for lam in lams)
    assert node_radius(plants, K) == pytest.approx(float(cov.matrix_set().spectral_radii().max()), abs=1e-9)
    assert node_radius(plants, K) < 1.0


def _swap(data, label, j):
    """Column j of every proof's deflated directions swapped with the first column of its basis V⊥ (both
    stay orthonormal and orthogonal to each other: only the exact argument can tell)."""
    for pr in data["controllers"][label]["proofs"]:
        V0 = np.array(pr["transform"]["deflated"])
        V = np.array(pr["transform"]["basis"])
        V0[:, j], V[:, 0] = V[:, 0].copy(), V0[:, j].copy()
        pr["transform"]["deflated"], pr["transform"]["basis"] = V0.tolist(), V.tolist()


def _extra(data, label):
    """A third deflated direction taken from V⊥ (the certificate matrices, R, P and G cut to match)."""
    for pr in data["controllers"][label]["proofs"]:
        V0 = np.array(pr["transform"]["deflated"])
        V = np.array(pr["transform"]["basis"])
        pr["transform"]["deflated"] = np.column_stack([V0, V[:, -1]]).tolist()
        pr["transform"]["basis"] = V[:, :-1].tolist()
        pr["transform"]["lyapunov_transform"] = np.array(pr["transform"]["lyapunov_transform"])[:-1, :-1].tolist()
        pr["matrices"] = np.array(pr["matrices"])[:, :-1, :-1].tolist()
        pr["P"] = [np.array(P)[:-1, :-1].tolist() for P in pr["P"]]
        if pr["G"] is not None:
            pr["G"] = np.array(pr["G"])[:-1, :-1].tolist()


def _rotate(data, label):
    """Another orthonormal basis of the same deflated span (a rotation): the claim does not change."""
    c, s = np.cos(0.7), np.sin(0.7)
    for pr in data["controllers"][label]["proofs"]:
        V0 = np.array(pr["transform"]["deflated"])
        pr["transform"]["deflated"] = (V0 @ np.array([[c, -s], [s, c]])).tolist()


def test_checker_re_derives_two_directions_from_stored_data(two_posts):
    """The certificate of the synthetic loop checks without the problem (the lift argument needs only the
    stored lift), for each of the two directions; any basis of the span is accepted, a swapped or an extra
    direction is not."""
    *_, cert = two_posts
    e = cert["controllers"]["smc_seo"]
    assert e["complement_rate"] is not None and e["complement_rate"] < 1
    assert e["scope"] == "the motion relative to the invariant z = 1 subspace (2 directions, one per drive)"
    assert e["physical"]["dropped_unit"] == 2
    res = check(cert)
    assert res.valid, res.summary()
    (law,) = res.laws
    assert law.status == "relative" and "invariant z = 1 subspace (2 directions, one per drive)" in law.statement
    assert any("2 z = 1 directions invariant on the whole box (exact lift argument re-run for each)" in c
               for c in res.checked)
    rotated = copy.deepcopy(dict(cert))
    _rotate(rotated, "smc_seo")
    assert check(issue(rotated)).valid
    for j in (0, 1):
        swapped = copy.deepcopy(dict(cert))
        _swap(swapped, "smc_seo", j)
        res = check(issue(swapped))
        assert not res.valid and f"deflated direction {j} is not an eigenvector for z = 1" in _whats(res), j
    extra = copy.deepcopy(dict(cert))
    _extra(extra, "smc_seo")
    res = check(issue(extra))
    assert not res.valid and "deflated direction 2 is not an eigenvector for z = 1" in _whats(res)


def test_checker_refuses_a_scope_or_radius_of_another_count(two_posts):
    *_, cert = two_posts
    one = copy.deepcopy(dict(cert))
    one["controllers"]["smc_seo"]["scope"] = "the motion relative to the invariant z = 1 line"
    assert "is not the proofs'" in _whats(check(issue(one)))
    drop = copy.deepcopy(dict(cert))
    drop["controllers"]["smc_seo"]["physical"]["dropped_unit"] = 1
    assert "leave out 1 unit eigenvalue(s), the proofs deflate 2" in _whats(check(issue(drop)))


# ------------------------------------------------------------------------------------------- the half car


@pytest.fixture(scope="module")
def half():
    """`studio certify` of the two-post half car's observer law (the rate only: no parameter-margin search)."""
    from studio import pipeline
    from studio.problem import load_problem

    problem = load_problem(HALF)
    sp = pipeline.plant_of(problem)
    model, _ = pipeline.plants_of(problem, sp)
    K = pipeline.design_of(problem, model).controllers["smc_seo"]
    cert = pipeline.certify(problem, kinds=["smc_seo"], find_gamma=False, workers=1).document()
    return problem, sp, K, cert


def test_half_car_observer_certified_relative_to_both_post_offsets(half):
    problem, sp, K, cert = half
    e = cert["controllers"]["smc_seo"]
    assert e["strict"] is False and e["rate"] is None and 0 < e["complement_rate"] < 1
    assert all(np.array(p["transform"]["deflated"]).shape[1] == 2 for p in e["proofs"]) and e["proofs"]
    assert e["scope"] == "the motion relative to the invariant z = 1 subspace (2 directions, one per drive)"
    assert "2 times, semisimple" in e["unit_circle_mode"] and e["physical"]["dropped_unit"] == 2
    res = check_against_problem(cert, problem=problem)
    assert res.valid and res.rebuilt, res.summary()
    (law,) = res.laws
    assert law.status == "relative" and "(2 directions, one per drive)" in law.statement
    assert any("2 z = 1 directions invariant on the physical box (rational identity re-run on the problem's plant "
               "for each)" in c for c in res.checked)
    stored = check_against_problem(cert, rebuild=False)
    assert stored.valid and any("not re-run (--no-rebuild)" in c for c in stored.checked), stored.summary()


def test_half_car_deflated_directions_are_the_post_offsets(half):
    """Second way, from the geometry alone: raising the front post by 1 lifts the front wheel and the body point
    above the front axle by 1 and leaves the rear at 0 (x_c - a_f θ = 1, x_c + a_r θ = 0), and likewise at the
    rear; these two [x0; u0] span the plant parts of the deflated directions."""
    problem, sp, K, cert = half
    pr = cert["controllers"]["smc_seo"]["proofs"][0]
    V0, T = np.array(pr["transform"]["deflated"]), np.array(pr["transform"]["scaling"])
    a_f, a_r = problem.params_model["a_f"], problem.params_model["a_r"]
    L = a_f + a_r
    front = [a_r / L, -1 / L, 1, 0, 0, 0, 0, 0, 1, 0]
    rear = [a_f / L, 1 / L, 0, 1, 0, 0, 0, 0, 0, 1]
    X = V0 / T[:, None]
    n = sp.n
    _, _, C = sp.matrices(problem.params_model)
    P = np.vstack([X[:n], K.Ck @ X[n:] + K.Dk @ (C @ X[:n])])  # [x0; u0]: the drive the controller holds
    offsets = np.array([front, rear]).T
    coef = np.linalg.lstsq(P, offsets, rcond=None)[0]
    assert np.abs(P @ coef - offsets).max() < 1e-9 and np.linalg.matrix_rank(coef) == 2


def test_half_car_complement_rate_dominates_dense_grid(half):
    """Second way, on a 9 x 9 grid of the box: the closed loop of studio.loop has z = 1 twice with two
    independent eigenvectors (semisimple), the deflated span is invariant there, and every other eigenvalue
    is below the certified complement rate; the quotient V⊥ᵀ A V⊥ has exactly those other eigenvalues."""
    problem, sp, K, cert = half
    e = cert["controllers"]["smc_seo"]
    pr = e["proofs"][0]
    V0, V, T = (np.array(pr["transform"][k]) for k in ("deflated", "basis", "scaling"))
    box = Box.from_dict(cert["box"])
    worst = 0.0
    for th in itertools.product(*[np.linspace(lo, hi, 9) for lo, hi in zip(box.lo, box.hi)]):
        Ac, Bc, C = sp.matrices(box.params(th))
        Ad, Bd = zoh(Ac, Bc, problem.ts)
        A = T[:, None] * closed_loop_matrix(Ad, Bd, C, K) / T[None, :]
        lam = np.linalg.eigvals(A)
        unit = np.abs(lam - 1) < 1e-8
        assert unit.sum() == 2
        s = np.linalg.svd(A - np.eye(len(A)), compute_uv=False)
        assert (s < 1e-10).sum() == 2 and s[-3] > 1e-6  # geometric multiplicity 2: semisimple
        assert np.abs(A @ V0 - V0).max() < 1e-12
        rest = float(np.abs(lam[~unit]).max())
        quotient = float(np.abs(np.linalg.eigvals(V.T @ A @ V)).max())
        assert quotient == pytest.approx(rest, abs=1e-9)
        worst = max(worst, rest)
    assert worst < e["complement_rate"]


def test_half_car_tampered_direction_fails_against_the_problem(half):
    problem, sp, K, cert = half
    swapped = copy.deepcopy(dict(cert))
    _swap(swapped, "smc_seo", 1)
    res = check_against_problem(issue(swapped), problem=problem)
    assert not res.valid
    assert "is not an eigenvector for z = 1, neither at the nodes" in _whats(res, "smc_seo")


def test_spectral_radius_one_is_not_called_unstable(monkeypatch):
    """Without the deflation the observer law's loop has spectral radius 1 at every point (the two offsets),
    the nominal point included: the entry and the checker's sentence say "not strictly stable already at the
    nominal point ... eigenvalue on the unit circle", never "unstable" (which the quarter car's observer law,
    radius > 1, keeps: tests/test_certificate.py).

    The two unit eigenvalues come out of ``eigvals`` as 1 ± a few 1e-16, on either side of 1 depending on the
    BLAS kernel; the sentence is the same whichever side the stated radii fall on (UNIT_TOL). That the pair is
    exactly 1 (semisimple) and the rest well inside: test_half_car_complement_rate_dominates_dense_grid."""
    from studio import pipeline
    from studio.cover import cover_box
    from studio.lmi import certify as lc
    from studio.problem import load_problem

    monkeypatch.setattr(lc, "cover_box", functools.partial(cover_box, deflate=False))
    problem = load_problem(HALF)
    cert = pipeline.certify(problem, kinds=["smc_seo"], find_gamma=False, workers=1).document()
    e = cert["controllers"]["smc_seo"]
    ph = e["physical"]
    assert e["unit_circle_mode"] is None
    assert ph["max_spectral_radius"] == pytest.approx(1.0, abs=1e-12)
    assert ph["nominal_radius"] == pytest.approx(1.0, abs=1e-12)
    assert "not strictly stable at a physical point of the box: spectral radius 1 (eigenvalue on the unit circle)" \
        in e["why_no_rate"] and "unstable" not in e["why_no_rate"]
    assert "not strictly stable already at the nominal point (spectral radius 1, eigenvalue on the unit circle)" \
        in e["why_no_rate"]

    want = "not strictly stable already at the nominal point: spectral radius 1 (eigenvalue on the unit circle)"
    res = check_against_problem(cert, problem=problem)
    assert res.valid, res.summary()
    (law_res,) = res.laws
    assert want in law_res.reason and "unstable" not in law_res.statement + law_res.reason, law_res.reason
    # the same sentence whichever side of 1 the last bits fall (what another BLAS kernel gives), never the
    # corner's sentence that a nominal radius of 1 - 1e-15 chose before
    for nominal, worst in ((1.0 - 2e-15, 1.0 - 1e-15), (1.0 - 2e-15, 1.0 + 3e-15), (1.0 + 2e-15, 1.0 + 3e-15)):
        forged = copy.deepcopy(cert)
        forged["controllers"]["smc_seo"]["physical"].update(nominal_radius=nominal, max_spectral_radius=worst)
        res = check_against_problem(issue(forged), problem=problem)
        assert res.valid, res.summary()
        (law_res,) = res.laws
        assert want in law_res.reason and "unstable" not in law_res.statement + law_res.reason, (nominal, worst)
