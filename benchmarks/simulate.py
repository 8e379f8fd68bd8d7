"""Benchmark: the batched closed-loop simulator against per-sample loops of scipy and python-control.

1000 parameter points drawn uniformly from the quarter car's box x 120,000 steps (10 min at Ts = 5 ms)
of the paper's closed loop (plant + sliding-mode controller, built by studio.loop.closed_loop), driven by
an ISO 8608 road target and its feed-forward drive.

``scipy.signal.dlsim``, ``control.forced_response`` and the package's single-run ``studio.lti.lsim`` are Python
or per-sample loops: they are run on a few samples only and the time for 1000 samples is EXTRAPOLATED
linearly (said so in the table). The batch is run in full, on all 1000 samples; its results are checked
against dlsim on the samples both ran.

Usage::

    .venv/bin/python benchmarks/simulate.py [--samples 1000] [--steps 120000] [--controller smc_seo]
                                            [--loop-samples 3]
    .venv/bin/python benchmarks/simulate.py --quick     # 20 points x 2000 steps (smoke test, seconds)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

# small dense matrices: threaded BLAS only oversubscribes the two cores (as ./run sets it)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _timed(fn, repeat=1):
    """Best wall time over ``repeat`` runs (the machine is shared: the best run is the least disturbed)
    and the CPU time of that run (all threads)."""
    best, cpu = np.inf, np.nan
    out = None
    for _ in range(repeat):
        out = None
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        dt, dc = time.perf_counter() - t, time.process_time() - c
        if dt < best:
            best, cpu = dt, dc
    return best, out, cpu


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=120_000)
    ap.add_argument("--controller", default="smc_seo", choices=["smc", "smc_de", "smc_seo"])
    ap.add_argument("--loop-samples", type=int, default=3, help="samples run by the per-sample loops")
    ap.add_argument("--repeat", type=int, default=3, help="runs of the batch; the best is reported")
    ap.add_argument("--problem", default=str(ROOT / "problems" / "quarter_car_paper.toml"))
    ap.add_argument("--quick", action="store_true", help="smoke test: 20 points x 2000 steps, 2 loop samples, once")
    args = ap.parse_args(argv)
    if args.quick:
        args.samples, args.steps, args.loop_samples, args.repeat = 20, 2000, 2, 1

    import control
    import scipy.signal

    from studio import kernels
    from studio.box import box_points
    from studio.discretize import discretize
    from studio.feedforward import feedforward
    from studio.kernels import simulate_loops
    from studio.loop import closed_loop
    from studio.lti import lsim
    from studio.pipeline import design_of, plant_of, plants_of
    from studio.problem import load_problem
    from studio.rig import ActuatorLimits, MeasurementNoise, Rig
    from studio.signals import iso8608_road
    from studio.verify import loops_at_points

    problem = load_problem(args.problem)
    sp = plant_of(problem)
    model, system = plants_of(problem, sp)
    ctrl = design_of(problem, model).controllers[args.controller]
    ts = problem.ts
    N = args.steps
    tgt = problem.target
    road = iso8608_road(road_class=tgt.road_class, speed=tgt.speed, length=N * ts, ts=ts, seed=tgt.seed)
    r, _ = lsim(system.A, system.B, system.C, system.D, road[:, None])
    u_ff = np.asarray(feedforward(model, r).u_ff)
    points = box_points(problem.box, problem.params_model, kind="random", n=args.samples, seed=0)

    t_build, stack, _ = _timed(lambda: loops_at_points(sp, points, ctrl, ts=ts))
    # warm-up (numba compiles once and caches on disk)
    t_jit, _, _ = _timed(lambda: simulate_loops(stack, u_ff[:50], r[:50], ts=ts))
    t_batch, sim, c_batch = _timed(lambda: simulate_loops(stack, u_ff, r, ts=ts), repeat=args.repeat)
    k = min(args.loop_samples, args.samples)
    y_first, u_first = sim.y[:k].copy(), sim.u[:k].copy()
    del sim  # 1000 x 120,000 x 3 doubles = 2.9 GB
    limits = ActuatorLimits(u_min=[-0.05], u_max=[0.05], rate_max=[0.5])
    noise = MeasurementNoise(std=0.01 * np.sqrt(np.mean(r**2, axis=0)), seed=1)
    Rig(limits=limits, noise=noise).simulate(stack, u_ff[:50], r[:50], ts=ts)
    t_rig, rig, c_rig = _timed(lambda: Rig(limits=limits, noise=noise).simulate(stack, u_ff, r, ts=ts))
    del rig

    w = np.hstack([u_ff, r])
    loops = []
    for pt in points[:k]:
        d = discretize(sp, pt, ts)
        cl = closed_loop(d.A, d.B, d.C, ctrl)
        loops.append(cl)

    def run_dlsim():
        return [scipy.signal.dlsim((cl.A, cl.B, cl.C, cl.D, ts), w)[1] for cl in loops]

    def run_control():
        T = np.arange(N) * ts
        return [control.forced_response(control.ss(cl.A, cl.B, cl.C, cl.D, ts), T=T, U=w.T).outputs.T
                for cl in loops]

    def run_lsim():
        return [lsim(cl.A, cl.B, cl.C, cl.D, w)[0] for cl in loops]

    t_dlsim, ys_dlsim, _ = _timed(run_dlsim)
    t_control, ys_control, _ = _timed(run_control)
    t_lsim, _, _ = _timed(run_lsim)
    p, m = system.p, system.m
    err = max(
        np.max(np.abs(y_first[s] - ys_dlsim[s][:, :p])) / np.max(np.abs(ys_dlsim[s][:, :p])) for s in range(k)
    )
    err_c = max(
        np.max(np.abs(u_first[s] - ys_control[s][:, p:p + m])) / np.max(np.abs(ys_control[s][:, p:p + m]))
        for s in range(k)
    )

    S = args.samples
    rows = [
        ("studio.kernels.simulate_loops (linear)", S, t_batch, t_batch,
         f"measured, best of {args.repeat}; CPU {c_batch:.2f} s"),
        ("studio.kernels.simulate_loops (rig: limits + noise)", S, t_rig, t_rig, f"measured; CPU {c_rig:.2f} s"),
        ("scipy.signal.dlsim, looped", k, t_dlsim, t_dlsim * S / k, f"extrapolated from {k}"),
        ("control.forced_response, looped", k, t_control, t_control * S / k, f"extrapolated from {k}"),
        ("studio.lti.lsim (blocked numpy), looped", k, t_lsim, t_lsim * S / k, f"extrapolated from {k}"),
    ]
    nx = stack.nx
    print(f"quarter car, controller {args.controller} (closed loop: {nx} states, inputs [u_ff; r], outputs "
          f"[y; u]), {S} parameter points x {N} steps (Ts = {ts} s, {N * ts:.0f} s of road)")
    print(f"threads: {kernels.threads()}, CPUs: {os.cpu_count()}, load average before: "
          f"{os.getloadavg()[0]:.2f}; numba warm-up (cached compile) {t_jit:.2f} s; "
          f"building {S} loops {t_build:.2f} s")
    head = f"{'method':52s}{'samples run':>12s}{'time run [s]':>14s}{'time for ' + str(S) + ' [s]':>18s}" \
           f"{'x batch':>10s}  how"
    print(head)
    print("-" * len(head))
    for name, n_run, t_run, t_all, how in rows:
        print(f"{name:52s}{n_run:12d}{t_run:14.3f}{t_all:18.2f}{t_all / t_batch:10.1f}  {how}")
    print(f"batch vs dlsim on the {k} common samples: max relative difference {err:.1e} (y); "
          f"vs forced_response {err_c:.1e} (u)")
    target = 5.0
    print(f"target: the batch in under {target:.0f} s on 2 cores -> {'met' if t_batch < target else 'NOT met'} "
          f"({t_batch:.2f} s wall, {c_batch:.2f} s CPU; load average after: {os.getloadavg()[0]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
