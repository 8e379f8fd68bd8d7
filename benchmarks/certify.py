"""Benchmark of the certificate LMIs: cvxpy compile time, Clarabel solve time, total.

    .venv/bin/python benchmarks/certify.py

Quarter car (paper problem): one controller's analysis over the 32 nodes of the box cover (PDLF at
rate 1, fresh compile, then the DPP re-solve of a rate bisection), and a larger problem: the same loop on
a 3^5 = 243-node grid. Target: under 5 s for one controller's quarter-car analysis including compile.
"""

from __future__ import annotations

import time
from pathlib import Path

from studio.lmi import analysis
from studio.lmi.certify import box_of_problem
from studio.lmi.cover import cover_box
from studio.loop import closed_loop_matrix
from studio.pipeline import make_design, model_plants, symbolic_plant
from studio.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]


def one(label, ms, method="pdlf"):
    analysis._CACHE.clear()
    t0 = time.perf_counter()
    res = analysis.lyapunov_lmi(ms, 1.0, method=method)
    first = time.perf_counter() - t0
    t1 = time.perf_counter()
    rr = analysis.best_rate(ms, method=method, tol=1e-4, rate_max=1.0)
    bis = time.perf_counter() - t1
    print(f"{label:34s} nodes={ms.size:4d} n={ms.n:2d} {method:4s}  compile={res.record.compile_time:6.3f}s "
          f"solve={res.record.solve_time:6.3f}s total={first:6.3f}s  status={res.record.status:18s} "
          f"| bisection: {rr.n_solves:2d} solves, compile={rr.compile_time:5.3f}s solve={rr.solve_time:5.3f}s "
          f"total={bis:5.2f}s rate={rr.rate}")
    return first


def main():
    pr = load_problem(ROOT / "problems" / "quarter_car_paper.toml")
    sp = symbolic_plant(pr)
    model, _ = model_plants(pr, sp)
    des = make_design(pr, model)
    box = box_of_problem(pr, sp)
    worst = 0.0
    for kind, gamma in (("smc", 0.2), ("smc_de", 0.018), ("smc_seo", 1.0)):
        K = des.controllers[kind]
        t0 = time.perf_counter()
        cov = cover_box(sp, pr.ts, box.scaled(gamma), K, closed_loop=closed_loop_matrix)
        tc = time.perf_counter() - t0
        print(f"quarter car {kind}: cover (lift, 32 nodes, remainder, scaling) {tc:.2f}s")
        worst = max(worst, one(f"  quarter car {kind} gamma={gamma}", cov.matrix_set()) + tc)
    K = des.controllers["smc"]
    cov = cover_box(sp, pr.ts, box.scaled(0.2), K, closed_loop=closed_loop_matrix, counts=[3] * 5)
    one("  larger: smc on a 3^5 grid", cov.matrix_set())
    print(f"\nquarter car, one controller, cover + first LMI incl. compile: worst {worst:.2f}s (target < 5 s)")


if __name__ == "__main__":
    main()
