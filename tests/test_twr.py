"""The drive-file iteration baseline (studio.twr)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PROBLEMS

from studio import metrics
from studio.errors import ProblemError
from studio.frf import FRF, frf_of_model
from studio.lti import lsim
from studio.pipeline import plant_of, plants_of
from studio.problem import BaselineSpec, load_problem
from studio.signals import iso8608_road
from studio.twr import (
    apply_inverse,
    exact_frf,
    identify_rig,
    plant_runner,
    regularised_inverse,
    runs_to_match,
    twr_baseline,
)


@pytest.fixture(scope="module")
def quarter_car():
    problem = load_problem(PROBLEMS / "quarter_car_paper.toml")
    model, system = plants_of(problem, plant_of(problem))
    road = iso8608_road(road_class="C", speed=20.0, length=20.0, ts=problem.ts, seed=3)
    return model, system, road


def test_converges_on_the_nominal_system_with_an_exact_frf(quarter_car):
    model, _, road = quarter_car
    r, _ = lsim(model.A, model.B, model.C, model.D, road[:, None])
    settings = BaselineSpec(alpha=0.7, iterations=12)
    res = twr_baseline(model, r, settings=settings, frf=exact_frf(model))
    assert res.frf_source == "exact" and res.ident_runs == 0
    err = res.rms_error / np.sqrt(np.mean(r**2, axis=0))
    # monotone convergence; for an exact FRF the in-band error shrinks by (1 - alpha) per iteration,
    # the total error more slowly (band edges, the record's ends, the regularisation)
    assert np.all(np.diff(err, axis=0) <= 1e-12)
    assert np.all(err[1] < 0.85 * err[0])
    it = res.iterations_to_match([99.95, 99.9])
    assert it is not None and 0 < it <= 12
    assert res.rig_runs(it) == it + 1
    print(f"exact FRF on the nominal quarter car: VAF {res.vaf[it]} reached at iteration {it}")
    assert np.all(res.vaf[-1] > 99.95)
    # the history is the paper's VAF of the last response against the target (response first)
    np.testing.assert_array_equal(res.vaf[-1], metrics.vaf(res.y, r))


def test_identified_frf_matches_the_exact_one_and_converges(quarter_car):
    _, system, road = quarter_car
    run = plant_runner(system)
    frf = identify_rig(run, ts=system.Ts, m=1, band=(0.2, 40.0), seconds=120.0, nperseg=2048)
    Hx = frf_of_model(system.A, system.B, system.C, system.D, ts=system.Ts, freqs=frf.freqs)
    sel = (frf.freqs > 2.0) & (frf.freqs < 40.0)
    assert np.max(np.abs(frf.H[sel] - Hx[sel]) / np.abs(Hx[sel])) < 0.01
    r, _ = lsim(system.A, system.B, system.C, system.D, road[:, None])
    res = twr_baseline(system, r, settings=BaselineSpec(iterations=5, ident_seconds=120.0, nperseg=2048))
    assert res.frf_source == "identified" and res.ident_runs == 1 and res.rig_runs(0) == 2
    assert np.all(res.vaf[-1] > res.vaf[0]) and np.all(res.vaf[-1] > 99.8)


def test_inverse_inverts_the_frf_in_the_band(quarter_car):
    model, _, _ = quarter_car
    frf = exact_frf(model, nperseg=1024)
    inv = regularised_inverse(frf, band=(0.5, 40.0), beta=1e-9, coherence_min=0.5)
    prod = inv.Hinv @ frf.H  # (F, m, m): identity where the gate is 1
    full = inv.gate == 1.0
    np.testing.assert_allclose(prod[full, 0, 0], 1.0, atol=1e-4)
    assert np.all(inv.Hinv[(frf.freqs < 0.5) | (frf.freqs > 40.0)] == 0)
    # low coherence on one output: that output is dropped from the least squares there
    coh = np.ones((frf.freqs.size, 2))
    coh[:, 1] = 0.0
    inv1 = regularised_inverse(FRF(freqs=frf.freqs, H=frf.H, coherence=coh, ts=frf.ts), band=(0.5, 40.0),
                               beta=1e-9, coherence_min=0.5)
    assert np.all(inv1.Hinv[:, :, 1] == 0)
    np.testing.assert_allclose((inv1.Hinv[full, 0, 0] * frf.H[full, 0, 0]), 1.0, atol=1e-4)
    # whole-record application equals the frequency-domain product on a periodic in-band signal
    ts = model.Ts
    k = 10  # a frequency of the FRF grid
    t = np.arange(8 * 1024) * ts
    e = np.column_stack([np.sin(2 * np.pi * frf.freqs[k] * t)] * 2)
    u = apply_inverse(inv, e)
    expected = np.abs(inv.Hinv[k, 0, 0] + inv.Hinv[k, 0, 1])
    mid = slice(2048, 6144)
    # 1 %: the taper of the inverse impulse response smooths H+ over neighbouring bins
    assert np.std(u[mid, 0]) * np.sqrt(2) == pytest.approx(expected, rel=1e-2)


def test_runs_to_match_and_comparison():
    hist = np.array([[90.0, 80.0], [95.0, 99.0], [99.5, 99.2], [99.9, 99.1]])
    assert runs_to_match(hist, [99.0, 99.0]) == 2
    assert runs_to_match(hist, [99.95, 99.0]) is None
    assert runs_to_match(hist, [0.0, 0.0]) == 0


def test_bad_settings():
    with pytest.raises(ProblemError, match="alpha"):
        BaselineSpec(alpha=1.5)
    with pytest.raises(ProblemError, match="band"):
        BaselineSpec(band=(10.0, 1.0))
    with pytest.raises(ProblemError, match="identification run"):
        identify_rig(lambda u: u, ts=0.005, m=1, band=(1.0, 10.0), seconds=1.0, nperseg=1024)
