"""Acceptance criteria (studio.acceptance): each figure checked a second way, the [acceptance] section, and
`studio assess` on good and bad responses (exit 0 / 1 / 2, nothing written)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal
from conftest import PROBLEMS

from studio.acceptance import assess, pseudo_damage, running_rms, third_octave_bands
from studio.cli import main
from studio.errors import ProblemError, TargetError
from studio.io.drive import write_signal_csv
from studio.problem import AcceptanceSpec, load_problem, parse_problem

TS = 0.005


def _record(N=4000, seed=0):
    rng = np.random.default_rng(seed)
    return scipy.signal.lfilter([1.0], [1.0, -0.95], rng.standard_normal((N, 2)), axis=0)


def test_third_octave_bands_are_the_base_ten_series():
    b = third_octave_bands((0.5, 50.0))
    assert b[0, 1] == pytest.approx(10 ** -0.3) and b[-1, 1] == pytest.approx(10 ** 1.6)
    assert np.allclose(b[1:, 1] / b[:-1, 1], 10 ** 0.1)
    assert np.allclose(b[:, 2] / b[:, 0], 10 ** 0.1)
    assert b.shape[0] == 20  # 10^(-3/10) .. 10^(16/10): 0.50 .. 39.8 Hz (50.1 Hz lies outside)


def test_pseudo_damage_of_a_sine_counts_its_cycles():
    t = np.arange(0, 10, 0.001)
    x = 2.0 * np.sin(2 * np.pi * 3.0 * t + 0.3)  # 30 cycles of range 4
    assert pseudo_damage(x, 5.0) == pytest.approx(30 * 4.0**5, rel=0.04)
    assert pseudo_damage(2 * x, 5.0) / pseudo_damage(x, 5.0) == pytest.approx(2.0**5)


def test_running_rms_against_a_loop():
    x = _record(300)
    n = 17
    direct = np.array([np.sqrt(np.mean(x[i:i + n] ** 2, axis=0)) for i in range(300 - n + 1)])
    assert np.allclose(running_rms(x, n), direct, rtol=1e-10)


def test_criteria_against_a_second_computation():
    r = _record()
    y = 1.03 * r  # +0.26 dB in every band, pseudo-damage 1.03^5, RMS error 0.03
    a = assess(y, r, ts=TS, spec=AcceptanceSpec(), names=["a", "b"])
    for j, o in enumerate("ab"):
        assert a.get("psd_db", o).value == pytest.approx(20 * math.log10(1.03), abs=1e-9)
        assert a.get("damage", o).value == pytest.approx(1.03**5, rel=1e-9)
        assert a.get("rms_error", o).value == pytest.approx(0.03, rel=1e-9)
        var = np.var(y[:, j])
        assert a.get("vaf", o).value == pytest.approx((1 - np.var(y[:, j] - r[:, j]) / var) * 100)
    assert a.passed


def test_a_missed_shock_fails_the_windowed_error_only():
    r = _record(8000)
    y = r.copy()
    y[4000:4005] += 2 * r.std(axis=0)  # whole-record RMS error 0.05, over 0.5 s 0.45
    a = assess(y, r, ts=TS, spec=AcceptanceSpec(vaf_min=95.0, damage_ratio=(0.5, 4.0)), names=["a", "b"])
    assert a.get("rms_error", "a").passed and a.get("vaf", "a").passed
    assert not a.get("window_error", "a").passed
    assert not a.passed and "NOT accepted" in a.table()


def test_a_spectral_error_in_one_band_fails_the_psd_criterion():
    r = _record(8000)
    b, a_ = scipy.signal.iirpeak(20.0, 3.0, fs=1 / TS)
    y = r + 1.5 * scipy.signal.filtfilt(b, a_, r, axis=0)
    a = assess(y, r, ts=TS, spec=AcceptanceSpec(), names=["a", "b"])
    c = a.get("psd_db", "a")
    assert not c.passed and 15 <= c.detail["worst_band_hz"] <= 26


def test_acceptance_section_defaults_and_unknown_keys():
    base = {"problem": {"name": "x"}, "plant": {"builder": "quarter_car", "outputs": ["body_velocity"], "ts": 0.005},
            "parameters": {"model": {"m_c": 200.0, "m_w": 33.0, "c_c": 9000.0, "c_w": 20000.0, "d_c": 1200.0}}}
    assert parse_problem(base).acceptance == AcceptanceSpec()
    p = parse_problem(base | {"acceptance": {"vaf_min": 99.9, "damage_ratio": [0.9, 1.1]}})
    assert p.acceptance.vaf_min == 99.9 and p.acceptance.damage_ratio == (0.9, 1.1)
    with pytest.raises(ProblemError, match="unknown key.*allowed keys"):
        parse_problem(base | {"acceptance": {"vaf": 99}})
    with pytest.raises(ProblemError, match="damage_ratio"):
        parse_problem(base | {"acceptance": {"damage_ratio": [1.1, 1.2]}})
    with pytest.raises(TargetError, match="window"):
        assess(_record(100), _record(100), ts=TS, spec=AcceptanceSpec(window=5.0), names=["a", "b"])


@pytest.fixture(scope="module")
def paper_target():
    from studio.pipeline import plant_of, plants_of, target_of

    prob = load_problem(PROBLEMS / "quarter_car_paper.toml")
    sp = plant_of(prob)
    _, system = plants_of(prob, sp)
    return prob, np.asarray(target_of(prob, system).r)


def test_studio_assess_exit_codes(paper_target, tmp_path, capsys):
    prob, r = paper_target
    names = list(prob.outputs)
    path = PROBLEMS / "quarter_car_paper.toml"
    good = write_signal_csv(tmp_path / "good.csv", r * 1.001, names=names, ts=prob.ts)
    assert main(["assess", str(path), "--response", str(good)]) == 0
    assert "accepted: every criterion passes" in capsys.readouterr().out
    poor = write_signal_csv(tmp_path / "poor.csv", r * 0.7, names=names, ts=prob.ts)
    assert main(["assess", str(path), "--response", str(poor)]) == 1
    before = sorted(p.name for p in tmp_path.iterdir())
    bad = {
        "channels": write_signal_csv(tmp_path / "channels.csv", r, names=["a", "b"], ts=prob.ts),
        "ts": write_signal_csv(tmp_path / "ts.csv", r, names=names, ts=2 * prob.ts),
        "short": write_signal_csv(tmp_path / "short.csv", r[:500], names=names, ts=prob.ts),
    }
    text = (tmp_path / "good.csv").read_text().splitlines()
    text[100] = ",".join(text[100].split(",")[:2] + ["nan"])
    (tmp_path / "nan.csv").write_text("\n".join(text) + "\n")
    bad["nan"] = tmp_path / "nan.csv"
    before = sorted(p.name for p in tmp_path.iterdir())
    for why, f in bad.items():
        assert main(["assess", str(path), "--response", str(f)]) == 2, why
        err = capsys.readouterr().err
        assert "error:" in err and "Traceback" not in err, why
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_acceptance_of_each_run_says_why_one_cannot_be_judged(paper_target):
    from types import SimpleNamespace

    from studio.pipeline import Target, acceptance_of

    prob, r = paper_target
    target = Target(t=np.arange(r.shape[0]) * prob.ts, r=r, info={})
    diverged = r.copy()
    diverged[-1] = np.inf
    out = acceptance_of(prob, {"good": SimpleNamespace(y=r * 1.001), "bad": SimpleNamespace(y=diverged)}, target)
    assert out["good"].passed and out["bad"] == "the run diverged"
    short = Target(t=target.t[:80], r=r[:80], info={})
    assert "window" in acceptance_of(prob, {"good": SimpleNamespace(y=r[:80])}, short)["good"]
