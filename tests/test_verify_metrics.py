"""The box verification's figures: the table's statistics at every point (studio.kernels.run_statistics) and the
spectral and comfort figures at the points shown (studio.verify, ``spectra``), against the full computation of
studio.comfort.tracking_metrics at every point."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import PROBLEMS

from studio import pipeline
from studio.comfort import tracking_metrics
from studio.errors import DimensionError
from studio.kernels import run_statistics
from studio.metrics import vaf, vaf_from_variances
from studio.problem import load_problem
from studio.rig import rig_from_settings
from studio.verify import _shown_points, loops_at_points, verify_over_box

TABLE = ("vaf", "rms_error", "peak_error", "relative_rms_error", "drive_rms", "drive_peak", "drive_stroke",
         "drive_velocity_rms", "drive_velocity_peak")
SPECTRAL = ("band_rms_error", "relative_band_error", "psd_error_db", "wk_rms_response")


@pytest.mark.parametrize("shared", [True, False])
def test_run_statistics_equal_the_numpy_figures(shared):
    rng = np.random.default_rng(3)
    S, N, p, m, ts = 5, 777, 3, 2, 0.004
    r = rng.standard_normal((N, p)) + 0.3 if shared else rng.standard_normal((S, N, p))
    y = (r if not shared else r[None]) + 0.05 * rng.standard_normal((S, N, p)) + 1.0
    u = np.cumsum(rng.standard_normal((S, N, m)), axis=1)
    st = run_statistics(y, r, u, ts=ts)
    mt = tracking_metrics(y, r, u, ts, band=(1.0, 100.0))
    np.testing.assert_allclose(vaf_from_variances(st.var_y, st.var_e), vaf(y, r), rtol=1e-12)
    np.testing.assert_allclose(st.var_y, np.var(y, axis=1), rtol=1e-11)
    for name in ("rms_error", "peak_error", "drive_rms", "drive_peak", "drive_stroke", "drive_velocity_rms",
                 "drive_velocity_peak"):
        np.testing.assert_allclose(getattr(st, name), getattr(mt, name), rtol=1e-11, err_msg=name)
    np.testing.assert_array_equal(st.peak_y, np.max(np.abs(y), axis=1))
    assert st.finite.all()
    y[2, 100, 1] = np.nan
    u[4, 7, 0] = np.inf
    assert run_statistics(y, r, u, ts=ts).finite.tolist() == [True, True, False, True, False]
    with pytest.raises(DimensionError, match="expected y"):
        run_statistics(y[0], r, u, ts=ts)


@pytest.fixture(scope="module")
def small_box():
    problem = load_problem(PROBLEMS / "quarter_car_rig.toml")
    problem = dataclasses.replace(problem, target=dataclasses.replace(problem.target, length=4.0),
                                  verify=dataclasses.replace(problem.verify, points=("random",), samples=5),
                                  controller=dataclasses.replace(problem.controller, design="given"))
    res = pipeline.run(problem)
    controllers = {"ff": None, **res.design.controllers}
    return problem, res, controllers


def test_shown_points_equal_the_full_computation(small_box):
    """At every point the table's figures, and at the points shown (the system point, each law's worst points)
    the band figures and the W_k weighting, equal tracking_metrics over the whole simulated batch; elsewhere
    the spectral figures are NaN unless ``spectra="all"``, which gives them at every point."""
    problem, res, controllers = small_box
    sp = res.symbolic
    wk = pipeline.acceleration_outputs(sp)
    assert wk  # the weighting is part of what is compared
    kw = dict(ts=problem.ts, box=problem.box, model_params=problem.params_model,
              system_params=problem.params_system, settings=problem.verify, wk_channels=wk)
    r = np.asarray(res.target.r)
    shown = verify_over_box(sp, controllers, res.drive.u_ff, r, **kw)
    every = verify_over_box(sp, controllers, res.drive.u_ff, r, spectra="all", **kw)
    rig = rig_from_settings(problem.verify, sp)
    S = len(shown.points)
    for kind, ctrl in controllers.items():
        # the full computation, a second way: the same loops simulated, every figure by tracking_metrics
        stack = loops_at_points(sp, list(shown.points), ctrl, ts=problem.ts, with_gamma=rig.nonlinear is not None)
        sim = rig.simulate(stack, res.drive.u_ff, r, ts=problem.ts, points=list(shown.points))
        full = tracking_metrics(sim.y_measured, r, sim.u, problem.ts, band=problem.verify.band, wk_channels=wk)
        ms, me = shown.metrics[kind], every.metrics[kind]
        idx = _shown_points(ms.vaf, shown.spectral_radius[kind], 1)
        assert 1 in idx and len(idx) < S
        full_vaf = np.where(shown.unstable(kind)[:, None], np.nan, full.vaf)  # no VAF where the loop grows
        for name in TABLE:
            want = full_vaf if name == "vaf" else getattr(full, name)
            np.testing.assert_allclose(getattr(ms, name), want, rtol=1e-9, err_msg=name)
            np.testing.assert_array_equal(getattr(ms, name), getattr(me, name))
        for name in SPECTRAL:
            a, b = getattr(ms, name), getattr(full, name)
            np.testing.assert_allclose(a[idx], b[idx], rtol=1e-12, err_msg=name)
            np.testing.assert_allclose(getattr(me, name), b, rtol=1e-12, err_msg=name)
            rest = np.setdiff1d(np.arange(S), idx)
            assert np.isnan(a[rest]).all(), name
        np.testing.assert_allclose(ms.wk_rms_target, full.wk_rms_target, rtol=1e-12)
        w_s, w_e = shown.worst(kind), every.worst(kind)
        assert w_s["band_points"] == len(idx) and w_e["band_points"] == S
        assert w_s["vaf"] == w_e["vaf"] and w_s["drive_peak"] == w_e["drive_peak"]
        assert w_s["spectral_radius"] == w_e["spectral_radius"]
        assert all(a <= b for a, b in zip(w_s["band_rms_error"], w_e["band_rms_error"]))


def test_a_diverged_run_is_the_worst_case_everywhere(small_box):
    """A run whose record blows up gets VAF -inf and +inf error figures, band figures included, without a
    spectrum of it being attempted."""
    from studio.verify import _box_metrics

    problem, res, _ = small_box
    r = np.asarray(res.target.r)
    y = np.stack([r * 1.01, r * 0.99, r * 1.02])
    u = np.ones((3, r.shape[0], 1)) * np.linspace(0, 1, r.shape[0])[None, :, None]
    y[2, 10:] = 1e120
    mt = _box_metrics(y, r, u, problem.ts, band=None, wk_channels=(1,), rho=np.array([0.5, 0.5, 0.9]),
                      system_index=1)
    assert np.all(mt.vaf[2] == -np.inf) and np.all(mt.rms_error[2] == np.inf)
    assert np.all(mt.band_rms_error[2] == np.inf) and np.isfinite(mt.band_rms_error[1]).all()
    assert mt.wk_rms_target.shape == (3, 2) and np.isfinite(mt.wk_rms_target[:, 1]).all()
    assert np.isnan(mt.wk_rms_target[:, 0]).all()
    with pytest.raises(DimensionError, match="spectra"):
        _box_metrics(y, r, u, problem.ts, band=None, wk_channels=(), rho=np.zeros(3), system_index=1, spectra="x")
