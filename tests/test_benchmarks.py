"""Smoke test of every script in benchmarks/: ``python benchmarks/X.py --quick`` exits 0, prints its figures
(and the cross-checks it prints hold), and writes nothing into benchmarks/results/.

The scripts run in subprocesses, two at a time (the machine's two cores), all started by the first test
that needs one; their temporary files go under pytest's tmp folder (TMPDIR)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
RESULTS = BENCH / "results"
NUMBER = r"[-+]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?"

#: script -> regular expressions its --quick output must match (one figure or table row each)
FIGURES = {
    "certify": [rf"new\s+wall\s+{NUMBER} s", r"SDPs\s+\d+", rf"smc\s+rate\s+{NUMBER}"],
    "commands": [rf"run --no-report \(20 s target\)\s+{NUMBER}\s+{NUMBER}\s+{NUMBER}"],
    "feedforward": [rf"stable_inversion\s+NMP shaker.*{NUMBER} s", rf"lq_tracking\s+quarter car.*{NUMBER} s",
                    rf"dense lifted QP \(cvxpy \+ Clarabel\)\s+100\s+{NUMBER} s\s+optimal",
                    r"interior point at N = 2,000: \d+ iterations"],
    "four_poster": [rf"run\s+{NUMBER} s wall", rf"run \+ verify \+ TWR\s+{NUMBER} s wall",
                    rf"verify \d+ points\s+{NUMBER} s wall", rf"smc_de\s+worst VAF over the box\s+{NUMBER} %"],
    "multi_actuator": [rf"smc_de\s+{NUMBER}", r"half car", r"full car"],
    "rig_worst_case": [rf"picked\s+\|\s+{NUMBER}/\s*{NUMBER}\s+{NUMBER}", rf"total {NUMBER} s"],
    "iterate": [rf"smc_de\s+run\s+2: VAF {NUMBER} / {NUMBER}", rf"baseline update\s+\d+: VAF {NUMBER} / {NUMBER}"],
    "scale": [r"states params\s+lift", rf"4\s+1\s+multi-affine\s+1\s+2\s+{NUMBER}.*certified"],
    "simulate": [rf"studio.kernels.simulate_loops \(linear\)\s+20\s+{NUMBER}",
                 rf"scipy.signal.dlsim, looped\s+2\s+{NUMBER}"],
}
TIMEOUT = 900  # s per script: generous, the machine may be shared


def _snapshot() -> dict:
    return {p.relative_to(RESULTS).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(RESULTS.rglob("*")) if p.is_file()}


def _run(name: str, tmp: Path) -> tuple[subprocess.CompletedProcess, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", TMPDIR=str(tmp))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(BENCH / f"{name}.py"), "--quick"], cwd=tmp, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT)
    return proc, time.perf_counter() - t0


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """All quick runs, started at once on two workers; the results folder before and after."""
    before = _snapshot()
    pool = ThreadPoolExecutor(max_workers=2)
    futures = {}
    for name in FIGURES:
        tmp = tmp_path_factory.mktemp(f"bench-{name}")
        futures[name] = pool.submit(_run, name, tmp)
    done = {name: f.result() for name, f in futures.items()}
    pool.shutdown()
    return done, before, _snapshot()


def test_every_benchmark_is_smoke_tested():
    scripts = {p.stem for p in BENCH.glob("*.py")} - {"compare_results"}  # a tool, tested below
    assert scripts == set(FIGURES)
    for name in scripts:
        assert "--quick" in (BENCH / f"{name}.py").read_text(), name


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_quick_run_prints_its_figures(runs, name):
    proc, seconds = runs[0][name]
    assert proc.returncode == 0, f"{name} --quick: rc {proc.returncode} after {seconds:.0f} s\n{proc.stderr[-3000:]}"
    for pattern in FIGURES[name]:
        assert re.search(pattern, proc.stdout), f"{name} --quick printed no line matching {pattern!r}:\n" \
                                                f"{proc.stdout[-3000:]}"
    assert "Traceback" not in proc.stderr


def test_quick_runs_write_nothing_into_results(runs):
    _, before, after = runs
    assert after == before


def test_quick_cross_checks_hold(runs):
    """The second ways the benchmarks print agree at the quick sizes too."""
    out = {name: proc.stdout for name, (proc, _) in runs[0].items()}
    agree = [float(x) for x in re.findall(rf"agreement ({NUMBER})", out["feedforward"])]
    assert agree and max(agree) < 1e-6  # the methods against the dense lifted least squares
    m = re.search(rf"max relative difference ({NUMBER}) \(y\); vs forced_response ({NUMBER})", out["simulate"])
    assert m and max(float(m[1]), float(m[2])) < 1e-9  # the batch against dlsim and forced_response
    m = re.search(rf"system point of the batch vs the single run: max VAF difference ({NUMBER}) %", out["four_poster"])
    assert m and float(m[1]) < 1e-9


def test_compare_results(tmp_path):
    """benchmarks/compare_results.py: 0 for equal figures, 1 for a number beyond the tolerance."""
    doc = {"controllers": {"smc": {"vaf": [99.5, 98.25], "rms_error": 1e-3}}, "timing": {"total": 1.0}}
    for sub, vaf in (("old", 98.25), ("same", 98.25), ("new", 98.25 * (1 + 1e-6))):
        (tmp_path / sub / "qc").mkdir(parents=True)
        d = json.loads(json.dumps(doc))
        d["controllers"]["smc"]["vaf"][1] = vaf
        d["timing"]["total"] = 2.0 if sub != "old" else 1.0  # timings are ignored
        (tmp_path / sub / "qc" / "results.json").write_text(json.dumps(d))
    script = str(BENCH / "compare_results.py")
    same = subprocess.run([sys.executable, script, tmp_path / "old", tmp_path / "same"], capture_output=True, text=True)
    assert same.returncode == 0, same.stdout + same.stderr
    assert "3 numbers, 0 beyond" in same.stdout
    new = subprocess.run([sys.executable, script, tmp_path / "old", tmp_path / "new"], capture_output=True, text=True)
    assert new.returncode == 1 and "1 beyond" in new.stdout and "/controllers/smc/vaf[1]" in new.stdout
