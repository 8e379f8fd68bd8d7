"""Boxes of many parameters: the monomial lift, the memory estimate before a grid or cover is allocated (a box out of
reach is a DesignError, exit 3, that names what would make it feasible) and the bounded design vertex sets."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from studio import box as box_mod
from studio import pipeline
from studio.box import Box, grid_bytes, grid_cells, grid_shape
from studio.cover import affine_lift, check_cover_size, cover_bytes, ratio_parameters
from studio.discretize import zoh
from studio.errors import DesignError, exit_code
from studio.problem import parse_problem

ROOT = Path(__file__).resolve().parents[1]
PAYLOAD = {"m_c": [1100.0, 1500.0], "I_p": [1600.0, 2200.0], "m_wf": [75.0, 95.0], "c_cf": [36000.0, 46000.0],
           "d_cf": [2700.0, 3600.0]}


def half_car(box=PAYLOAD):
    path = ROOT / "problems" / "half_car_two_post.toml"
    data = tomllib.loads(path.read_text())
    data["parameters"]["box"] = dict(box)
    return parse_problem(data, path=path)


@pytest.fixture(scope="module")
def hc():
    pr = half_car()
    sp = pipeline.plant_of(pr)
    return pr, sp, pipeline.box_of(pr, sp)


def test_monomial_lift_of_a_payload_box(hc):
    pr, sp, box = hc
    lift = affine_lift(sp, box, pr.ts, multi_affine=False)
    # three entries per mass (1/m, c/m, d/m): 9 ratios, where fitting the entries on each other needs 39
    assert set(lift.basis) == {f"{a}/{m}" for a in ("1", "c_cf", "d_cf") for m in ("m_c", "I_p", "m_wf")}
    assert "rational identity proven exactly" in lift.proof
    # the lift reproduces the plant (a second way: the builder's matrices) at random points of the box
    rng = np.random.default_rng(3)
    for _ in range(5):
        th = box.lo + rng.random(box.d) * box.widths
        A, B, C = sp.matrices(box.params(th))
        A2, B2, C2 = lift.matrices(lift.phi(th))
        for x, y in ((A, A2), (B, B2), (C, C2)):
            assert np.allclose(np.asarray(x, dtype=float), y, rtol=1e-12, atol=1e-9)
    # the image of the box lies in the phi-box
    th = box.lo + rng.random((20, box.d)) * box.widths
    ph = np.array([lift.phi(t) for t in th])
    assert (ph >= lift.box.lo - 1e-12).all() and (ph <= lift.box.hi + 1e-12).all()
    per = ratio_parameters(lift)
    assert per == {"m_c": 3, "I_p": 3, "m_wf": 3, "c_cf": 3, "d_cf": 3}


def test_grid_estimate_matches_the_grid():
    b = Box(("a", "b", "c"), [0, 0, 1], [1, 2, 1], [0.5, 1, 1])
    shape, N, Nc = grid_shape(b, [3, 4, 5])
    nodes, cells, lo, hi = grid_cells(b, [3, 4, 5])
    assert shape == (3, 4, 1) and N == nodes.shape[0] == 12 and Nc == len(cells) == 6
    assert grid_bytes(b, [3, 4, 5]) > nodes.nbytes


def test_huge_grid_is_a_design_error_not_a_memory_error():
    d = 40
    b = Box(tuple(f"p{j}" for j in range(d)), np.zeros(d), np.ones(d), np.full(d, 0.5))
    with pytest.raises(DesignError, match="would need about .* GB") as exc:
        grid_cells(b, [2] * d)
    assert exit_code(exc.value) == 3


def test_cover_out_of_reach_says_what_would_make_it_feasible(hc, monkeypatch):
    pr, sp, box = hc
    lift = affine_lift(sp, box, pr.ts, multi_affine=False)
    need = cover_bytes(lift, [2] * lift.box.d, 14)
    check_cover_size(lift, [2] * lift.box.d, 14)  # within the default budget
    monkeypatch.setattr(box_mod, "MEMORY_BUDGET", need // 2)
    with pytest.raises(DesignError) as exc:
        check_cover_size(lift, [2] * lift.box.d, 14)
    msg = str(exc.value)
    assert "out of reach" in msg and "512 nodes" in msg and "9 ratios" in msg
    assert "m_c enters 3" in msg and "remove it from [parameters.box]" in msg
    assert exit_code(exc.value) == 3


def test_design_plants_are_bounded(hc):
    from studio.lmi.synthesis import design_plants, vertex_plants

    pr, sp, box = hc
    lift = affine_lift(sp, box, pr.ts, multi_affine=False)
    syn, screen, what = design_plants(lift, pr.ts, max_vertices=64, max_screen=600)
    assert len(syn) == 32 and len(screen) == 512 and "physical corners" in what
    # the synthesis plants are the physical plants at the box corners (a second way: the builder + ZOH)
    A, B, C = sp.matrices(box.params(box.lo))
    Ad, Bd = zoh(np.asarray(A, dtype=float), np.asarray(B, dtype=float), pr.ts)
    assert np.allclose(syn[0][0], Ad, atol=1e-9) and np.allclose(syn[0][1], Bd, atol=1e-9)
    syn2, screen2, _ = design_plants(lift, pr.ts, max_vertices=16, max_screen=100)
    assert len(syn2) == 16 and len(screen2) == 16 + 100
    # few ratios (the problem's own box: the two tyre stiffnesses, now 2 ratios c_wf, c_wr with the exact
    # coefficients 1/80, 1/70 where the fit of the entries on each other took 3): the phi-box corners for both
    pr0 = half_car({"c_wf": [360000.0, 440000.0], "c_wr": [360000.0, 440000.0]})
    small = affine_lift(sp, pipeline.box_of(pr0, sp), pr.ts)
    s1, s2, _ = design_plants(small, pr.ts)
    assert len(s1) == len(s2) == len(vertex_plants(small, pr.ts)) == 2 ** small.box.d == 4
    # the multi-affine lift of the payload box: its 32 corners, each the physical plant at a corner of the box
    psi = affine_lift(sp, box, pr.ts)
    s1, s2, _ = design_plants(psi, pr.ts)
    assert len(s1) == len(s2) == 32
    A, B, C = sp.matrices(box.params(box.hi))
    Ad, Bd = zoh(np.asarray(A, dtype=float), np.asarray(B, dtype=float), pr.ts)
    j = [k for k, (Ak, _, _) in enumerate(s1) if np.allclose(Ak, Ad, atol=1e-9)]
    assert len(j) == 1 and np.allclose(s1[j[0]][1], Bd, atol=1e-9)


def _interpolation_check(lift, controller, counts, n_points, rng):
    """Largest ratio |A_cl(ψ) - Σ α_i A_cl(ψ_i)| / bound over random points of the cells (must be <= 1)."""
    from studio.cover import _controller_mats, entry_bounds
    from studio.loop import closed_loop_matrix

    Ak, Bk, Ck, Dk = _controller_mats(controller)
    nodes, cells, clo, chi = grid_cells(lift.box, counts)
    ent, _ = entry_bounds(lift, clo, chi, {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk})

    def acl(ph):
        Ac, Bc, C = lift.matrices(ph)
        Ad, Bd = zoh(Ac, Bc, lift.Ts)
        return closed_loop_matrix(Ad, Bd, C, controller)

    node_m = [acl(ph) for ph in nodes]
    n = lift.n
    worst = 0.0
    for c, cell in enumerate(cells):
        lo, hi = clo[c], chi[c]
        for _ in range(n_points):
            u = rng.random(lift.box.d)
            ph = lo + u * (hi - lo)
            interp = np.zeros_like(node_m[0])
            for i in cell:
                w = np.prod([(1 - u[j]) if np.isclose(nodes[i][j], lo[j]) else u[j] for j in range(lift.box.d)])
                interp += w * node_m[i]
            err = np.abs(acl(ph) - interp)
            assert np.allclose(err[n:], 0.0, atol=1e-9)  # the controller rows are affine: exact
            worst = max(worst, float((err[:n] / ent[c]).max()))
    return worst, ent


def test_multi_affine_cover_coordinates_and_remainder(hc):
    """The payload box is covered in ψ = (1/m_c, 1/I_p, c_cf, d_cf, 1/m_wf) (every point a physical plant); the
    multilinear interpolation remainder stays inside the entrywise bounds at random points (a second way: the
    exact closed loop against the interpolant of the corner loops)."""
    pr, sp, box = hc
    lift = affine_lift(sp, box, pr.ts)
    assert lift.multi_affine and lift.basis == ("1/m_c", "1/I_p", "c_cf", "d_cf", "1/m_wf")
    assert lift.monomials.shape == (9, 5) and set(np.unique(lift.monomials)) <= {0, 1}
    assert np.allclose(lift.box.lo, [1 / 1500, 1 / 2200, 36000, 2700, 1 / 95])
    assert np.allclose(lift.box.hi, [1 / 1100, 1 / 1600, 46000, 3600, 1 / 75])
    # the affine (phi) lift of the same plant, for comparison: 9 ratios
    assert affine_lift(sp, box, pr.ts, multi_affine=False).box.d == 9
    model = pipeline.plants_of(pr, sp)[0]
    K = pipeline.design_of(pr, model).controllers["smc"]
    rng = np.random.default_rng(7)
    worst, ent = _interpolation_check(lift, K, [2] * 5, 12, rng)
    assert 0.0 < worst <= 1.0
    worst2, ent2 = _interpolation_check(lift, K, [3, 2, 2, 2, 2], 4, rng)
    assert worst2 <= 1.0 and ent2.max() < ent.max()  # refining the first coordinate shrinks the bound


def test_inexact_coefficients_are_bounded_in_the_remainder():
    """Quarter car with the wheel mass fixed: c_c enters as c_c/33 (1/33 is no double): the lift keeps the exact
    fractions, the matrices the rounded doubles, and the entry bounds carry what the rounding can move (tiny, but
    counted); where every coefficient is a double nothing is added."""
    from fractions import Fraction

    from studio.cover import _coefficient_rounding, _controller_mats

    path = ROOT / "problems" / "quarter_car_paper.toml"
    data = tomllib.loads(path.read_text())
    data["parameters"]["system"] = dict(data["parameters"]["model"])
    data["parameters"]["box"] = {"m_c": [180.0, 220.0], "c_c": [8100.0, 9900.0]}
    pr = parse_problem(data, path=path)
    sp = pipeline.plant_of(pr)
    box = pipeline.box_of(pr, sp)
    lift = affine_lift(sp, box, pr.ts)
    assert lift.multi_affine and lift.basis == ("1/m_c", "c_c") and lift.box.d == 2
    assert "exact fractional coefficients" in lift.proof
    assert any(Fraction(float(Fraction(x))) != Fraction(x) for row in lift.coefficients for x in row)
    K = pipeline.design_of(pr, pipeline.plants_of(pr, sp)[0]).controllers["smc"]
    Km = dict(zip(("Ak", "Bk", "Ck", "Dk"), _controller_mats(K)))
    nodes, cells, clo, chi = grid_cells(lift.box, [2, 2])
    rnd = _coefficient_rounding(lift, clo, chi, Km)
    assert rnd is not None and 0.0 < rnd.max() < 1e-12
    # the lift's matrices against the builder (a second way) at a random point
    th = box.lo + 0.3 * box.widths
    A, B, C = sp.matrices(box.params(th))
    A2, B2, C2 = lift.matrices(lift.phi(th))
    assert np.allclose(A, A2, rtol=1e-13, atol=1e-9) and np.allclose(B, B2, rtol=1e-13, atol=1e-9)
    data["parameters"]["box"] = {"m_c": [180.0, 220.0]}
    pr1 = parse_problem(data, path=path)
    lift1 = affine_lift(sp, pipeline.box_of(pr1, sp), pr.ts)
    assert all(Fraction(float(Fraction(x))) == Fraction(x) for row in lift1.coefficients for x in row)
    _, _, lo1, hi1 = grid_cells(lift1.box, [2] * lift1.box.d)
    assert _coefficient_rounding(lift1, lo1, hi1, Km) is None


def test_certify_out_of_reach_is_exit_3_before_allocating(hc, monkeypatch):
    from studio.lmi.certify import certify_controller

    pr, sp, box = hc
    K = pipeline.design_of(pr, pipeline.plants_of(pr, sp)[0]).controllers["smc"]
    monkeypatch.setattr(box_mod, "MEMORY_BUDGET", 2**20)
    with pytest.raises(DesignError, match=r"out of reach: 32 nodes \(5 coordinates psi") as exc:
        certify_controller(sp, pr.ts, box, K, find_gamma=False)
    assert exit_code(exc.value) == 3 and "hold " in str(exc.value)
