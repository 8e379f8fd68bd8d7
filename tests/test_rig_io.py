"""What a run hands a rig, end to end through the CLI: the drive file (CSV and RPC III), a target given as
RPC III giving the VAFs of the same target as CSV, and `studio export` whose compiled replay equals the
controller of results.json to rounding."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest
from conftest import PROBLEMS

from studio.cli import main
from studio.io.csv import read_csv, write_csv
from studio.io.rpc3 import read_rpc3, write_rpc3
from studio.problem import load_problem

PAPER = PROBLEMS / "quarter_car_paper.toml"
CC = shutil.which("cc")


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["run", str(PAPER), "--out", str(out), "--no-report", "--quiet"]) == 0
    return out, json.loads((out / "results.json").read_text())


def test_drive_files_are_the_feed_forward_drive(paper_run):
    out, res = paper_run
    t, u, ts = read_csv(out / "drive.csv", res["inputs"], ts=res["ts"])
    t2, u2, info = read_rpc3(out / "drive.tim", channels=res["inputs"], ts=res["ts"])
    assert u.shape == (res["target"]["samples"], 1) and info.Ts == res["ts"]
    np.testing.assert_allclose(u2, u, rtol=6e-8, atol=1e-12 * np.abs(u).max())  # float32 storage
    # second way: the drive rebuilt by the pipeline on the same problem
    from studio.pipeline import run

    r = run(load_problem(PAPER))
    np.testing.assert_array_equal(u, np.asarray(r.drive.u_ff))
    assert abs(float(np.sqrt(np.mean(u**2))) - res["controllers"]["ff"]["rms_drive"]) < 1e-12
    # the predicted model response is the design model's, the system's is the feed-forward-only run
    _, ym, _ = read_csv(out / "predicted_model.csv", res["outputs"], ts=res["ts"])
    _, ys, _ = read_csv(out / "predicted_system.csv", res["outputs"], ts=res["ts"])
    np.testing.assert_array_equal(ym, np.asarray(r.drive.y_d))
    np.testing.assert_array_equal(ys, np.asarray(r.simulations["ff"].y))
    for name, digest in res["files"].items():
        assert (out / name).is_file(), name
        import hashlib

        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest


def test_rsp_target_gives_the_csv_vafs(paper_run, tmp_path):
    out, res = paper_run
    from studio.pipeline import run

    r = run(load_problem(PAPER))
    csv = tmp_path / "road.csv"
    rsp = tmp_path / "road.rsp"
    write_csv(csv, r.target.t, r.target.r, columns=res["outputs"])
    write_rpc3(rsp, np.asarray(r.target.r), names=res["outputs"], units=["m/s", "m/s^2"], ts=res["ts"])
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", str(PAPER), "--target", str(csv), "--out", str(a), "--no-report", "--quiet"]) == 0
    assert main(["run", str(PAPER), "--target", str(rsp), "--out", str(b), "--no-report", "--quiet"]) == 0
    ra, rb = (json.loads((d / "results.json").read_text()) for d in (a, b))
    for kind in ra["controllers"]:
        # float32 storage of the .rsp: VAF within 1e-4 points of the CSV's (exact: 64-bit CSV)
        np.testing.assert_allclose(ra["controllers"][kind]["vaf"], res["controllers"][kind]["vaf"], rtol=1e-9)
        np.testing.assert_allclose(rb["controllers"][kind]["vaf"], ra["controllers"][kind]["vaf"], atol=1e-4)


@pytest.mark.parametrize("edit, match", [
    ("names", "no channel"), ("ts", "ratio 1.4142136 is not a fraction"), ("truncate", "truncated|short|size"),
    ("binary", "RPC"),
])
def test_bad_rpc_targets_exit_2_and_write_nothing(tmp_path, capsys, edit, match):
    rsp = tmp_path / "road.rsp"
    data = np.random.default_rng(0).standard_normal((500, 2))
    names = ["body_velocity", "body_acceleration"] if edit != "names" else ["heave", "acc"]
    write_rpc3(rsp, data, names=names, units=["m/s", "m/s^2"], ts=0.005 * np.sqrt(2) if edit == "ts" else 0.005)
    if edit == "truncate":
        rsp.write_bytes(rsp.read_bytes()[:-700])
    if edit == "binary":
        rsp.write_bytes(bytes(range(256)) * 20)
    out = tmp_path / "out"
    rc = main(["run", str(PAPER), "--target", str(rsp), "--out", str(out), "--no-report", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    import re

    assert re.search(match, err, flags=re.I), err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


@pytest.mark.skipif(CC is None, reason="no C compiler 'cc' on this machine")
def test_export_replays_the_controllers_of_results_json(paper_run, tmp_path):
    _, res = paper_run
    out = tmp_path / "export"
    assert main(["export", str(PAPER), "--out", str(out), "--quiet"]) == 0
    rng = np.random.default_rng(3)
    e = rng.standard_normal((400, 2)) * np.array([0.01, 0.3])
    (tmp_path / "e.txt").write_text("\n".join(" ".join(repr(float(x)) for x in row) for row in e) + "\n")
    for kind in ("smc", "smc_de", "smc_seo"):
        exe = tmp_path / f"replay_{kind}"
        subprocess.run(f"cc -O2 -o '{exe}' '{out / kind}'/*.c -lm", shell=True, check=True)
        got = np.loadtxt(subprocess.run([str(exe)], input=(tmp_path / "e.txt").read_text(), capture_output=True,
                                        text=True, check=True).stdout.splitlines()).reshape(-1, 1)
        lti = {k: np.array(v, dtype=float) for k, v in res["controllers"][kind]["lti"].items()}
        nc = lti["A"].shape[0] if lti["A"].size else 0
        A, B = lti["A"].reshape(nc, nc), lti["B"].reshape(nc, 2)
        C, D = lti["C"].reshape(1, nc), lti["D"]
        x, want = np.zeros(nc), []
        for ek in e:
            want.append(C @ x + D @ ek)
            x = A @ x + B @ ek
        want = np.array(want)
        assert np.abs(got - want).max() <= 1e-12 * max(1.0, np.abs(want).max()), kind


def test_sample_road_files_are_regenerated_by_their_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_road", PROBLEMS / "make_quarter_car_road.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    t, r = mod.make_road()
    _, r_csv, ts = read_csv(PROBLEMS / "quarter_car_road.csv", list(mod.OUTPUTS), ts=mod.TS)
    _, r_rsp, info = read_rpc3(PROBLEMS / "quarter_car_road.rsp", channels=list(mod.OUTPUTS), ts=mod.TS)
    np.testing.assert_allclose(r_csv, r, rtol=1e-9, atol=0)
    np.testing.assert_allclose(r_rsp, r, rtol=6e-8, atol=1e-12)
    assert info.units == mod.UNITS and r.shape == (4000, 2)
