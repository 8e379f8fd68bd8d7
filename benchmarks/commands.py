"""Benchmark: the commands where a user waits, timed as the user runs them (whole processes, import included).

Jobs (each run ``--runs`` times, alternating, after one warm-up run that fills numba's disk cache):

* ``run``: ``studio run problems/quarter_car_paper.toml`` with report.html (20 s target), goal < 5 s;
* ``run --no-report`` of the same problem, the reference of the next ratio;
* ``run 10 min``: ``studio run`` of the paper problem and of ``quarter_car_limited.toml`` (drive limits) on the
  same 10-minute target (120,000 samples), ``--no-report``; goal: limited within 2.5x of unlimited;
* ``certify``: ``studio certify problems/quarter_car_paper.toml`` (three laws), goal < 6 s;
* ``certify --synthesize``, goal < 20 s.

Prints one table (min / median / max wall seconds and the goal) and writes it to
``benchmarks/results/commands.json``. The machine is shared: quote the spread, and ratios of jobs run side by
side in the same session.

Usage::

    .venv/bin/python benchmarks/commands.py [--runs 3] [--jobs run,certify,...]
    .venv/bin/python benchmarks/commands.py --quick    # smoke test: one `run --no-report`, no warm-up, no file
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PAPER = ROOT / "problems" / "quarter_car_paper.toml"
LIMITED = ROOT / "problems" / "quarter_car_limited.toml"


def _studio(*args):
    return [sys.executable, "-m", "studio", *map(str, args), "--quiet"]


def _ten_minute_target(folder: Path) -> Path:
    """The paper problem's ISO 8608 road, 600 s, through the system, as a CSV target."""
    import numpy as np

    from studio.io.csv import write_csv
    from studio.lti import lsim
    from studio.pipeline import plant_of, plants_of
    from studio.problem import load_problem
    from studio.signals import iso8608_road

    problem = load_problem(PAPER)
    _, system = plants_of(problem, plant_of(problem))
    t = problem.target
    road = iso8608_road(road_class=t.road_class, speed=t.speed, length=600.0, ts=problem.ts, seed=t.seed,
                        taper=t.taper)
    r, _ = lsim(system.A, system.B, system.C, system.D, road[:, None])
    path = folder / "target_10min.csv"
    write_csv(path, np.arange(r.shape[0]) * problem.ts, r, columns=problem.outputs)
    return path


def _time(cmd, env) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--jobs", default="run,run10,certify,synthesize")
    ap.add_argument("--quick", action="store_true",
                    help="smoke test: `studio run --no-report` of the paper problem once, no warm-up, no file")
    args = ap.parse_args(argv)
    jobs = {"quick"} if args.quick else set(args.jobs.split(","))
    if args.quick:
        args.runs = 1
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    with tempfile.TemporaryDirectory(prefix="studio-bench-") as tmp:
        tmp = Path(tmp)
        cases = {}
        if "run" in jobs:
            cases["run (report.html, 20 s target)"] = (_studio("run", PAPER, "--out", tmp / "a"), 5.0)
            cases["run --no-report (20 s target)"] = (_studio("run", PAPER, "--out", tmp / "b", "--no-report"), None)
        if "quick" in jobs:
            cases["run --no-report (20 s target)"] = (_studio("run", PAPER, "--out", tmp / "b", "--no-report"), None)
        if "run10" in jobs:
            target = _ten_minute_target(tmp)
            cases["run --no-report, 10 min target, no limits"] = (
                _studio("run", PAPER, "--out", tmp / "c", "--no-report", "--target", target), None)
            cases["run --no-report, 10 min target, drive limits"] = (
                _studio("run", LIMITED, "--out", tmp / "d", "--no-report", "--target", target), None)
        if "certify" in jobs:
            cases["certify (three laws)"] = (_studio("certify", PAPER, "--out", tmp / "e"), 6.0)
        if "synthesize" in jobs:
            cases["certify --synthesize"] = (_studio("certify", PAPER, "--out", tmp / "f", "--synthesize"), 20.0)
        for cmd, _ in cases.values() if not args.quick else ():  # warm-up: numba's cache, file system
            _time(cmd, env)
        times = {name: [] for name in cases}
        for _ in range(args.runs):
            for name, (cmd, _) in cases.items():
                times[name].append(_time(cmd, env))
    rows = []
    for name, ts in times.items():
        goal = cases[name][1]
        rows.append({"job": name, "min_s": min(ts), "median_s": statistics.median(ts), "max_s": max(ts),
                     "runs": len(ts), "goal_s": goal, "times_s": ts})
    a = "run --no-report, 10 min target, no limits"
    b = "run --no-report, 10 min target, drive limits"
    ratio = None
    if a in times and b in times:
        pair = [y / x for x, y in zip(times[a], times[b])]
        ratio = {"median_ratio": statistics.median(times[b]) / statistics.median(times[a]), "pairwise": pair,
                 "goal": 2.5}
    print(f"{'job':50s} {'min':>7s} {'median':>7s} {'max':>7s}  goal")
    for r in rows:
        goal = "" if r["goal_s"] is None else f"< {r['goal_s']:g} s"
        print(f"{r['job']:50s} {r['min_s']:7.2f} {r['median_s']:7.2f} {r['max_s']:7.2f}  {goal}")
    if ratio is not None:
        print(f"limited / unlimited on the 10 min target: {ratio['median_ratio']:.2f}x on the medians (pairs "
              f"{min(ratio['pairwise']):.2f}-{max(ratio['pairwise']):.2f}x), goal <= 2.5x")
    if args.quick:
        return 0
    out = ROOT / "benchmarks" / "results" / "commands.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"jobs": rows, "limited_over_unlimited": ratio, "cpus": os.cpu_count(),
                               "load_average": os.getloadavg()}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
