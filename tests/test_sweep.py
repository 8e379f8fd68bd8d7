"""Sweeps of designs x targets x box points (studio.sweep): Dask cluster == serial path."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from studio.cli import main
from studio.problem import load_problem
from studio.sweep import SweepSpec, read_table, run_sweep, sweep_tasks

PROBLEM_FILE = Path(__file__).resolve().parents[1] / "problems" / "quarter_car_paper.toml"
PROBLEM = load_problem(PROBLEM_FILE)
SPEC = SweepSpec(radius=(0.2, 0.4), seeds=(1,), length=4.0, points=("vertices",), kinds=("smc", "smc_de"))


def _same(rows_a, rows_b):
    assert len(rows_a) == len(rows_b)
    for a, b in zip(rows_a, rows_b):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], float) and math.isnan(a[k]):
                assert math.isnan(b[k]), k
            else:
                assert a[k] == b[k], (k, a[k], b[k])


def test_two_worker_cluster_gives_the_serial_table():
    tasks = sweep_tasks(PROBLEM, SPEC)
    assert len(tasks) == 2  # two designs x one target
    serial = run_sweep(PROBLEM, SPEC, scheduler="serial")
    # 34 points (32 vertices, model, system) x 3 controllers (ff, smc, smc_de) x 2 designs
    assert len(serial) == 2 * 3 * 34
    assert {r["radius"] for r in serial} == {0.2, 0.4}
    assert {r["movable_sliding_radius"] for r in serial} == pytest.approx([0.2, 0.4])
    dask = run_sweep(PROBLEM, SPEC, n_workers=2, progress=False)
    _same(serial, dask)  # bit for bit: the same task function on the same data
    # the design changes the result, the feed-forward-only rows do not depend on it
    ff = [r for r in serial if r["kind"] == "ff"]
    assert [r["vaf_body_velocity"] for r in ff if r["design_id"] == 0] == \
           [r["vaf_body_velocity"] for r in ff if r["design_id"] == 1]
    smc = [r for r in serial if r["kind"] == "smc" and r["point"] == "system"]
    assert smc[0]["vaf_body_velocity"] != smc[1]["vaf_body_velocity"]


def test_cli_sweep_writes_table_and_figure(tmp_path, capsys):
    code = main(["sweep", str(PROBLEM_FILE), "--scheduler", "serial", "--radius", "0.3", "--seeds", "1", "2",
                 "--length", "4", "--kinds", "smc", "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    rows = read_table(tmp_path / "sweep.csv")
    assert len(rows) == 2 * 2 * 34 and (tmp_path / "sweep_summary.png").stat().st_size > 1000
    assert {r["seed"] for r in rows} == {1, 2}
    direct = run_sweep(PROBLEM, SweepSpec(radius=(0.3,), seeds=(1, 2), length=4.0, kinds=("smc",)),
                       scheduler="serial")
    _same(direct, rows)  # the CSV keeps full precision
    assert "2 tasks" in capsys.readouterr().out


def test_sweep_rejects_target_sweeps_of_file_targets(tmp_path):
    import dataclasses

    from studio.errors import ProblemError
    from studio.problem import TargetSpec

    p = dataclasses.replace(PROBLEM, target=TargetSpec(kind="file", file=tmp_path / "x.csv"))
    with pytest.raises(ProblemError, match="synthetic target"):
        sweep_tasks(p, SweepSpec(seeds=(1, 2)))
