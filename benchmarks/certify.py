"""Benchmark of the certificate LMIs: cvxpy compile time, Clarabel solve time, total.

    .venv/bin/python benchmarks/certify.py            # LMI timings (about 1 min)
    .venv/bin/python benchmarks/certify.py --full     # also `studio certify` with and without --synthesize

Quarter car (paper problem), each controller of the problem file on the largest box it is certified on
(the whole box for the direct law; the estimator and observer designs with Φ = 0 / dead-beat L only on a
scaled box), and the LMI-synthesised estimator design on the whole box (48 refined nodes): the cover
(lift, nodes, entrywise remainder), the first multiplier LMI at rate 1 with a fresh compile, then the rate
search re-using the compiled problem. Larger problem: the same direct law on a 3^5 = 243-node grid.
Target: under 5 s for one controller's quarter-car analysis including compile.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from studio.cover import cover_box
from studio.lmi import analysis
from studio.lmi.certify import best_certified_rate
from studio.loop import closed_loop_matrix
from studio.pipeline import box_of, design_of, plant_of, plants_of
from studio.pipeline import certify as certify_problem
from studio.problem import load_problem
from studio.smc import build_controller, surface_from_S

ROOT = Path(__file__).resolve().parents[1]


def one(label, ms, method="pdlf"):
    analysis._CACHE.clear()
    t0 = time.perf_counter()
    res = analysis.lyapunov_lmi(ms, 1.0, method=method)
    first = time.perf_counter() - t0
    t1 = time.perf_counter()
    rr = best_certified_rate(ms, method=method, tol=1e-4, rate_max=1.0)
    bis = time.perf_counter() - t1
    rate = "-" if rr["rate"] is None else f"{rr['rate']:.6f}"
    print(f"{label:40s} nodes={ms.size:4d} n={ms.n:2d} {method:4s} compile={res.record.compile_time:6.3f}s "
          f"solve={res.record.solve_time:6.3f}s total={first:6.3f}s status={res.record.status:18s} "
          f"| rate search: {rr['n_solves']:2d} solves, solve={rr['solve_time']:5.2f}s total={bis:5.2f}s "
          f"rate={rate}")
    return first


def main():
    pr = load_problem(ROOT / "problems" / "quarter_car_paper.toml")
    sp = plant_of(pr)
    model, _ = plants_of(pr, sp)
    des = design_of(pr, model)
    box = box_of(pr, sp)
    worst = 0.0
    cases = [(f"problem {k} gamma={g}", des.controllers[k], g, None)
             for k, g in (("smc", 1.0), ("smc_de", 0.6), ("smc_seo", 0.28))]
    syn = surface_from_S(des.canonical, [[1.2344362207653194, 0.05691803999532307]], model.C, model.B)
    cases.append(("synthesised smc_de gamma=1", build_controller("smc_de", des.canonical, syn, np.diag([0.85]),
                                                                  Ts=pr.ts), 1.0, [2, 2, 2, 3, 2]))
    for label, K, gamma, counts in cases:
        t0 = time.perf_counter()
        cov = cover_box(sp, pr.ts, box.scaled(gamma), K, closed_loop=closed_loop_matrix, counts=counts)
        tc = time.perf_counter() - t0
        print(f"quarter car, {label}: cover (lift, {cov.nodes.shape[0]} nodes, remainder) {tc:.3f}s")
        worst = max(worst, one(f"  {label}", cov.matrix_set()) + tc)
    cov = cover_box(sp, pr.ts, box, des.controllers["smc"], closed_loop=closed_loop_matrix, counts=[3] * 5)
    one("  larger: smc on a 3^5 grid", cov.matrix_set())
    print(f"\nquarter car, one controller, cover + first LMI incl. compile: worst {worst:.2f}s (target < 5 s)")
    if "--full" in sys.argv:
        for synth in (False, True):
            t0 = time.perf_counter()
            certify_problem(pr, synthesize=synth)
            print(f"studio certify{' --synthesize' if synth else ''}: {time.perf_counter() - t0:.1f}s")


if __name__ == "__main__":
    main()
