"""Benchmark: the four-poster full car end to end: run, certify, check, and a 1000-point batch verification.

``problems/full_car_four_poster.toml`` (14 states, 4 drives, 7 outputs, Ts = 2.5 ms, 20 s = 8000 samples):

- ``run``: :func:`studio.pipeline.run` (design, target through the system, feed-forward, four runs on the
  system), best of ``--repeat``; and once with the box verification and the baseline, as ``studio run`` does
  for ``report.html``;
- ``certify``: :func:`studio.pipeline.certify` of the three laws over the box (PDLF, with the parameter margin
  search), the time per law, and :func:`studio.pipeline.check` of the result (no solver);
- ``verify``: :func:`studio.verify.verify_over_box` at 1000 random points of the box plus the model and the system,
  feed-forward and the three laws (4 x 1002 closed loops x 8000 steps on :mod:`studio.kernels`), against a
  10 s target on the machine's two cores, and apart the same loops built and simulated without the metrics
  (where the time goes: the table's figures at every point, :func:`studio.kernels.run_statistics`, and the
  band and W_k figures at the points shown); cross-checked: at the system point the batch gives the single
  run's VAF.

With ``--no-certify`` an existing output file's ``certify`` and ``check`` sections are kept (marked
``"carried_over": true``: measured by an earlier run).

The figures go to ``benchmarks/results/four_poster.json`` (with the load average, since the machine is
shared: compare figures measured in one run, as ratios).

Usage::

    .venv/bin/python benchmarks/four_poster.py [--samples 1000] [--repeat 3] [--no-certify]
    .venv/bin/python benchmarks/four_poster.py --quick   # smoke test: 2 s target, 4 random points, 3 TWR
                                                         # updates, once, no certificate, no file unless --out
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PROBLEM = ROOT / "problems" / "full_car_four_poster.toml"
OUT = ROOT / "benchmarks" / "results" / "four_poster.json"
VERIFY_TARGET_S = 10.0


def _timed(fn, repeat=1):
    """Best wall time over ``repeat`` runs (the least disturbed on a shared machine), its CPU time, the result."""
    best, cpu, out = np.inf, np.nan, None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        res = fn()
        dt, dc = time.perf_counter() - t, time.process_time() - c
        if dt < best:
            best, cpu, out = dt, dc, res
    return best, cpu, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1000, help="random points of the box in the batch verification")
    ap.add_argument("--repeat", type=int, default=3, help="runs of the timed steps; the best is reported")
    ap.add_argument("--no-certify", action="store_true", help="skip the certificate (about 5 minutes)")
    ap.add_argument("--out", help=f"where to write the figures (default {OUT.relative_to(ROOT)}; none with --quick)")
    ap.add_argument("--quick", action="store_true",
                    help="smoke test: 2 s target, 4 random points, 3 TWR updates, once, no certificate, "
                         "no file unless --out")
    args = ap.parse_args(argv)
    if args.quick:
        args.samples, args.repeat, args.no_certify = 4, 1, True

    from studio import kernels, pipeline
    from studio.kernels import simulate_loops
    from studio.problem import load_problem
    from studio.report import versions
    from studio.verify import loops_at_points, plants_at_points, verify_over_box

    load0 = os.getloadavg()[0]
    problem = load_problem(PROBLEM)
    if args.quick:
        problem = dataclasses.replace(problem, target=dataclasses.replace(problem.target, length=2.0),
                                      verify=dataclasses.replace(problem.verify, samples=4),
                                      baseline=dataclasses.replace(problem.baseline, iterations=3))
    t_load, _, _ = _timed(lambda: load_problem(PROBLEM))
    t_run, c_run, res = _timed(lambda: pipeline.run(problem), repeat=args.repeat)
    t_report, c_report, _ = _timed(lambda: pipeline.run(problem, verify=True, baseline=True))
    vaf = {k: [round(float(v), 4) for v in m["vaf"]] for k, m in res.metrics.items()}
    out = {
        "problem": str(PROBLEM.relative_to(ROOT)), "problem_hash": problem.file_hash,
        "plant": {"n": res.system.n, "m": res.system.m, "p": res.system.p, "ts": problem.ts,
                  "samples": int(res.target.r.shape[0])},
        "machine": {"cpus": os.cpu_count(), "numba_threads": kernels.threads(), "python": platform.python_version(),
                    "load_average_before": load0},
        "versions": versions(),
        "run": {"wall_s": t_run, "cpu_s": c_run, "best_of": args.repeat, "vaf": vaf,
                "spectral_radius": {k: m["spectral_radius"] for k, m in res.metrics.items()}},
        "run_with_verification_and_baseline": {"wall_s": t_report, "cpu_s": c_report},
    }
    print(f"full car on a four-poster: n = {res.system.n}, m = {res.system.m}, p = {res.system.p}, "
          f"Ts = {problem.ts} s, {res.target.r.shape[0]} samples; {os.cpu_count()} CPUs, load average {load0:.2f}")
    print(f"load problem          {t_load:8.3f} s")
    print(f"run                   {t_run:8.3f} s wall ({c_run:.2f} s CPU, best of {args.repeat}): design, target, "
          f"feed-forward, 4 runs on the system")
    print(f"run + verify + TWR    {t_report:8.3f} s wall ({c_report:.2f} s CPU; as `studio run` for report.html)")
    for k, v in vaf.items():
        print(f"    {k:8s} worst VAF {min(v):8.3f} %   spectral radius {res.metrics[k]['spectral_radius']:.6f}")

    # 1000-point batch verification
    settings = dataclasses.replace(problem.verify, points=("random",), samples=args.samples, seed=0)
    controllers = {"ff": None, **res.design.controllers}

    def batch(n):
        return verify_over_box(res.symbolic, controllers, res.drive.u_ff, res.target.r, ts=problem.ts,
                               box=problem.box, model_params=problem.params_model,
                               system_params=problem.params_system,
                               settings=dataclasses.replace(settings, samples=n))

    t_warm, _, _ = _timed(lambda: batch(2))  # numba compiles once (cached on disk)
    t_ver, c_ver, ver = _timed(lambda: batch(args.samples), repeat=args.repeat)
    npts = len(ver.points)
    sys_i = ver.labels.index("system")
    diff = max(float(np.max(np.abs(np.asarray(ver.metrics[k].vaf[sys_i]) - np.asarray(res.metrics[k]["vaf"]))))
               for k in controllers)
    worst = {k: [round(float(v), 4) for v in ver.worst(k)["vaf"]] for k in controllers}

    # the same loops and simulations without the metrics: where the time goes
    points = list(ver.points)

    def loops_and_simulations():
        plants = plants_at_points(res.symbolic, points, ts=problem.ts)
        t_sim = 0.0
        for ctrl in controllers.values():
            stack = loops_at_points(res.symbolic, points, ctrl, ts=problem.ts, plants=plants)
            t = time.perf_counter()
            sim = simulate_loops(stack, res.drive.u_ff, res.target.r, ts=problem.ts)
            t_sim += time.perf_counter() - t
            del sim
        return t_sim

    t_ks, c_ks, t_sim = _timed(loops_and_simulations, repeat=args.repeat)
    out["verify"] = {"points": npts, "laws": len(controllers), "steps": ver.steps, "wall_s": t_ver, "cpu_s": c_ver,
                     "best_of": args.repeat, "warm_up_s": t_warm, "target_s": VERIFY_TARGET_S,
                     "target_met": bool(t_ver < VERIFY_TARGET_S), "worst_vaf": worst,
                     "max_spectral_radius": {k: float(np.max(ver.spectral_radius[k])) for k in controllers},
                     "system_point_vs_single_run_max_vaf_difference": diff,
                     "loops_and_simulations_wall_s": t_ks, "simulations_wall_s": t_sim,
                     "metrics_wall_s": t_ver - t_ks}
    print(f"verify {npts} points  {t_ver:8.3f} s wall ({c_ver:.2f} s CPU, best of {args.repeat}; warm-up "
          f"{t_warm:.2f} s): {len(controllers)} laws x {npts} closed loops x {ver.steps} steps -> target "
          f"{VERIFY_TARGET_S:.0f} s {'met' if t_ver < VERIFY_TARGET_S else 'NOT met'}")
    print(f"    of which ZOH + loops + studio.kernels.simulate_loops {t_ks:.2f} s (simulations {t_sim:.2f} s), "
          f"metrics (studio.kernels.run_statistics at every point, band and W_k at the points shown) about "
          f"{t_ver - t_ks:.2f} s")
    print(f"    system point of the batch vs the single run: max VAF difference {diff:.1e} %")
    for k, v in worst.items():
        print(f"    {k:8s} worst VAF over the box {min(v):8.3f} %   spectral radius up to "
              f"{np.max(ver.spectral_radius[k]):.6f}")

    if not args.no_certify:
        t_cert, c_cert, cert = _timed(lambda: pipeline.certify(problem).document())
        t_check, c_check, chk = _timed(lambda: pipeline.check(cert), repeat=args.repeat)
        laws = {k: {"strict": e.get("strict"), "rate": e.get("rate"), "complement_rate": e.get("complement_rate"),
                    "gamma": e.get("gamma"), "nodes": (e.get("nodes") or {}).get("count"),
                    "time_s": (e.get("timing") or {}).get("total"), "why_no_rate": e.get("why_no_rate")}
                for k, e in cert["controllers"].items()}
        out["certify"] = {"wall_s": t_cert, "cpu_s": c_cert, "laws": laws, "box": cert["box"]}
        out["check"] = {"wall_s": t_check, "cpu_s": c_check, "valid": bool(chk.valid), "verdict": chk.verdict}
        print(f"certify               {t_cert:8.3f} s wall ({c_cert:.2f} s CPU)")
        for k, e in laws.items():
            tt = e["time_s"]
            print(f"    {k:8s} strict={e['strict']!s:5s} rate={e['rate']} gamma={e['gamma']} nodes={e['nodes']} "
                  f"({tt:.1f} s)" + (f": {str(e['why_no_rate'])[:140]}" if e["why_no_rate"] else ""))
        print(f"check                 {t_check:8.3f} s wall: {'VALID' if chk.valid else 'INVALID'}")

    out["machine"]["load_average_after"] = os.getloadavg()[0]
    if args.quick and args.out is None:
        return 0
    path = Path(args.out or OUT)
    if args.no_certify and path.is_file():  # keep the certificate's figures of an earlier run, marked as such
        old = json.loads(path.read_text())
        for key in ("certify", "check"):
            if key in old:
                out[key] = {**old[key], "carried_over": True}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1, allow_nan=False, default=float))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
