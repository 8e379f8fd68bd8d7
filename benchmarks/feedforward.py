"""Benchmark of studio.feedforward: a 10-minute target at 200 Hz (120,000 samples) for each method, each checked
against a dense or independent reference measured in the same run; results to benchmarks/results/feedforward.json.

    python benchmarks/feedforward.py                 # full run (several minutes on 2 cores)
    python benchmarks/feedforward.py --quick         # 2,000 samples, tiny references, no file (smoke test)
    python benchmarks/feedforward.py --cli 3         # also 3 alternating `studio run` pairs on a 10-minute target
    python benchmarks/feedforward.py --sparse-full   # also Clarabel on the whole sparse QP at full length (~1 min)
    python benchmarks/feedforward.py --cli 3 --cli-windowed   # the windowed OSQP in the `studio run` rotation too

Rigs: the NMP two-mass shaker (problems/two_mass_shaker_nmp.toml, square -> stable inversion), the paper's
quarter car (problems/quarter_car_paper.toml, p > m -> LQ tracking with drive and drive-rate regularisation)
and the same with the actuator limits of problems/quarter_car_limited.toml (constrained QP). Targets: a random
table displacement (2-30 Hz) with quiet lead-in / lead-out for the shaker; an ISO 8608 class C road at 20 m/s
driven through the *system* for the quarter car.

Unconstrained methods: the dense reference builds the lifted matrix G (G_ij = C A^(i-j-1) B) and solves the
stacked least squares (numpy lstsq); its length doubles from 250 until one solve takes longer than
--dense-budget seconds or the matrices would exceed --dense-memory GB.

Constrained job (one table, every row measured in this run):
  * the dense lifted QP (cvxpy + Clarabel) at a short length, against the interior point at that length;
  * the former windowed CasADi Opti('conic') + OSQP QP at a moderate length, against the interior point;
  * the alternatives to the interior point on the whole sparse QP (same CasADi stage matrices): Clarabel
    (sparse LDL, AMD ordering) and OSQP, at the moderate length;
  * the interior point at the full length, and the unconstrained LQ tracking at the full length (the ratio).
Agreement is the relative 2-norm difference of the drives and the relative cost difference (positive:
the row's drive costs more than the interior point's); a dense or sparse reference that is above the
interior point's cost by ~1e-11 while differing in u by ~1e-7 is the reference's own tolerance in flat
directions (both drives feasible).

--cli N: writes a 10-minute target CSV (the package's ISO 8608 road through the system, under a temporary
directory) and times `python -m studio.cli run PROBLEM --no-report --target FILE` for
problems/quarter_car_paper.toml and problems/quarter_car_limited.toml alternately, N times each after one
warm-up run of each (which also fills the numba cache): min / median / max and the ratio of the medians.
--cli-windowed adds the same limited problem with limits.qp_solver = "osqp" (the former windowed QP) to the
rotation.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studio import pipeline  # noqa: E402
from studio.feedforward import (  # noqa: E402
    _lti_run,
    _stage_qp,
    _stats,
    feedforward,
    limit_violation,
    normalize_limits,
)
from studio.io.csv import write_csv  # noqa: E402
from studio.lti import lsim  # noqa: E402
from studio.problem import load_problem  # noqa: E402
from studio.signals import iso8608_road  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "feedforward.json"


def load_model(name):
    problem = load_problem(ROOT / "problems" / f"{name}.toml")
    model, system = pipeline.plants_of(problem, pipeline.plant_of(problem))
    return problem, model, system


def shaker_target(N, ts, seed=7, quiet=50):
    rng = np.random.default_rng(seed)
    n = N - 2 * quiet
    f = np.fft.rfftfreq(n, ts)
    spec = np.where((f >= 2.0) & (f <= 30.0), np.exp(2j * np.pi * rng.random(f.size)), 0.0)
    x = np.fft.irfft(spec, n)
    k = min(200, n // 4)
    w = np.ones(n)
    w[:k] = 0.5 - 0.5 * np.cos(np.pi * np.arange(k) / k)
    w[n - k :] = w[:k][::-1]
    x = np.concatenate([np.zeros(quiet), x * w, np.zeros(quiet)])
    return (1e-3 * x / np.sqrt(np.mean(x**2)))[:, None]


def road_target(system, N, ts, seed=1):
    road = iso8608_road(road_class="C", speed=20.0, length=N * ts, ts=ts, seed=seed, taper=1.0)[:N]
    r, _ = lsim(system.A, system.B, system.C, system.D, road[:, None])
    return r


def lifted(plant, N):
    A, B, C = np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C)
    p, m = C.shape[0], B.shape[1]
    mk = np.zeros((N + 1, p, m))
    Ak = np.eye(A.shape[0])
    for k in range(N):
        mk[k + 1] = C @ Ak @ B  # mk[d] = C A^(d-1) B
        Ak = A @ Ak
    i = np.arange(N)
    d = i[:, None] - i[None, :]
    d = np.where(d > 0, d, 0)
    return mk[d].transpose(0, 2, 1, 3).reshape(N * p, N * m)


def _sqrt_weight(W, N):
    ev, V = np.linalg.eigh(W)
    return np.kron(np.eye(N), (V * np.sqrt(np.maximum(ev, 0))) @ V.T)


def dense_ls(plant, r, W, lam, mu):
    N, p = r.shape
    m = plant.B.shape[1]
    Wb = _sqrt_weight(W, N)
    D = np.eye(N * m) - np.eye(N * m, k=-m)
    M = np.vstack([Wb @ lifted(plant, N), math.sqrt(lam) * np.eye(N * m), math.sqrt(mu) * D])
    rhs = np.concatenate([Wb @ r.reshape(-1), np.zeros(2 * N * m)])
    return np.linalg.lstsq(M, rhs, rcond=None)[0].reshape(N, m)


def dense_qp(plant, r, W, lam, mu, bounds):
    """The dense lifted QP (single drive; ``bounds``: kind -> (1,) array) by cvxpy + Clarabel at tight
    tolerances."""
    import cvxpy as cp

    N, p = r.shape
    Wb = _sqrt_weight(W, N)
    u = cp.Variable(N)
    du = cp.hstack([u[0:1], u[1:] - u[:-1]])
    dd = cp.hstack([u[0:1], u[1:2] - 2 * u[0:1], u[2:] - 2 * u[1:-1] + u[:-2]])
    Ts = plant.Ts
    cons = [cp.abs(u) <= bounds["displacement"][0], cp.abs(du) <= bounds["velocity"][0] * Ts,
            cp.abs(dd) <= bounds["acceleration"][0] * Ts**2]
    obj = cp.sum_squares((Wb @ lifted(plant, N)) @ u - Wb @ r.reshape(-1)) + lam * cp.sum_squares(u)
    prob = cp.Problem(cp.Minimize(obj + mu * cp.sum_squares(du)), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return np.asarray(u.value).reshape(N, 1), prob.status, int(prob.solver_stats.num_iters)


def whole_sparse_qp(plant, r, W, lam, mu, bounds):
    """The whole-horizon QP in w = [w_0; ...; w_{N-1}], w_k = [x_k; u_{k-1}; u_{k-2}; u_k], from the same CasADi
    stage matrices as the interior point: 0.5 w' P w + q' w, Aeq w = beq (initial state, dynamics), -1 <= Din w
    <= 1."""
    import scipy.sparse as sp

    N = r.shape[0]
    m = plant.B.shape[1]
    st = _stage_qp(np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C), W, lam, mu, bounds, plant.Ts)
    nz = st.AB.shape[0]
    sel = sp.hstack([sp.eye(nz), sp.csc_matrix((nz, m))])
    Aeq = sp.vstack([
        sp.hstack([sel, sp.csc_matrix((nz, (N - 1) * (nz + m)))]),
        sp.kron(sp.eye(N - 1, N, k=1), sel) - sp.kron(sp.eye(N - 1, N), sp.csc_matrix(st.AB)),
    ]).tocsc()
    P = sp.triu(sp.kron(sp.eye(N), sp.csc_matrix(st.H))).tocsc()
    Din = sp.kron(sp.eye(N), sp.csc_matrix(st.D), format="csc")
    return P, (r @ st.Hwr.T).ravel(), Aeq, np.zeros(Aeq.shape[0]), Din, nz


def clarabel_whole(plant, r, W, lam, mu, bounds):
    import clarabel
    import scipy.sparse as sp

    P, q, Aeq, beq, Din, nz = whole_sparse_qp(plant, r, W, lam, mu, bounds)
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-12
    cones = [clarabel.ZeroConeT(Aeq.shape[0]), clarabel.NonnegativeConeT(2 * Din.shape[0])]
    solver = clarabel.DefaultSolver(P, q, sp.vstack([Aeq, Din, -Din]).tocsc(),
                                    np.concatenate([beq, np.ones(2 * Din.shape[0])]), cones, s)
    sol = solver.solve()
    return np.asarray(sol.x).reshape(r.shape[0], -1)[:, nz:], str(sol.status), int(sol.iterations)


def osqp_whole(plant, r, W, lam, mu, bounds):
    import osqp
    import scipy.sparse as sp

    P, q, Aeq, beq, Din, nz = whole_sparse_qp(plant, r, W, lam, mu, bounds)
    prob = osqp.OSQP()
    one = np.ones(Din.shape[0])
    prob.setup(P, q, sp.vstack([Aeq, Din]).tocsc(), np.concatenate([beq, -one]), np.concatenate([beq, one]),
               eps_abs=1e-6, eps_rel=1e-6, alpha=1.8, polishing=True, max_iter=400000, verbose=False)
    res = prob.solve()
    return np.asarray(res.x).reshape(r.shape[0], -1)[:, nz:], str(res.info.status), int(res.info.iter)


def timed(fn, repeat=1):
    best, out = math.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def relerr(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def cost_of(plant, u, r, W, lam, mu):
    A, B, C = np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C)
    x = _lti_run(A, B, u, np.zeros(A.shape[0]))[: r.shape[0]]
    return _stats(u, x @ C.T - r, r, W, lam, mu)[0]


def unconstrained_rows(N, budget, memory, ts, cases, *, n_first=250, repeat=3):
    rows = []
    for method, rig, plant, target, kw in cases:
        r = target(N)
        t_big, drv = timed(lambda: feedforward(plant, r, method=method, **kw), repeat)  # noqa: B023
        n_d, t_d, t_m, agree = 0, math.nan, math.nan, math.nan
        n_try = n_first
        while True:
            p, m = plant.C.shape[0], plant.B.shape[1]
            if 8 * n_try * (p + 2 * m) * n_try * m / 1e9 * 3 > memory:
                break
            rs = target(n_try)
            t1, small = timed(lambda: feedforward(plant, rs, method=method, **kw))  # noqa: B023
            W = np.asarray(small.report.weights.W)
            if method == "stable_inversion":
                lam, mu = 1e-14 * small.report.peak_gain ** 2, 0.0
            else:
                lam, mu = small.report.lam, small.report.mu
            t2, u_ref = timed(lambda: dense_ls(plant, rs, W, lam, mu))  # noqa: B023
            n_d, t_d, t_m = n_try, t2, t1
            k = n_try - 1 if method == "stable_inversion" else n_try  # last sample: held-target extension
            agree = relerr(small.u_ff[:k], u_ref[:k])
            print(f"  {method:17s} dense N = {n_try:6d}: dense {t2:8.3f} s, method {t1:7.3f} s, agreement {agree:.1e}",
                  flush=True)
            if t2 > budget:
                break
            n_try *= 2
        rows.append({"method": method, "rig": rig, "N": N, "time_s": t_big,
                     "residual_relative": max(drv.report.residual.relative), "dense_N": n_d,
                     "dense_time_s": t_d, "method_time_at_dense_N_s": t_m, "agreement": agree})
    return rows


def constrained_rows(car, car_system, limits, ts, N, n_short, n_mod, sparse_full, *, repeat=3):
    kw = dict(reg=1e-6, reg_rate=1e-5)
    bounds, _ = normalize_limits(limits, car.B.shape[1], ts)  # kind -> (m,) array, as feedforward reads them
    rows = []

    def add(solver, n, t, u, status, iterations, ref_u=None, ref_cost=None, W=None, lam=None, mu=None, r=None):
        row = {"solver": solver, "N": int(n), "time_s": float(t), "status": status, "iterations": iterations,
               "violation": max(limit_violation(u, bounds, ts).values())}
        if r is not None:
            J = cost_of(car, u, r, W, lam, mu)
            row["cost"] = J
            if ref_u is not None:
                row["agreement_u"] = relerr(u, ref_u)
                row["cost_vs_ipm"] = float((J - ref_cost) / ref_cost)
        rows.append(row)
        print(f"  {solver:34s} N = {n:7d}: {t:8.3f} s  {status} ({iterations})", flush=True)
        return row

    def ipm(n):
        r = road_target(car_system, n, ts)
        t, d = timed(lambda: feedforward(car, r, limits=limits, **kw), min(repeat, 2 if n >= N else 3))
        s = d.report.solver
        return r, t, d, s

    # first call: numba loads (or compiles, once per source version) the kernel; timed apart
    t_first, _ = timed(lambda: feedforward(car, road_target(car_system, min(300, n_short), ts), limits=limits, **kw))
    # short: dense QP against the interior point
    r, t, d, s = ipm(n_short)
    W, lam, mu = np.asarray(d.report.weights.W), d.report.lam, d.report.mu
    J_ipm = cost_of(car, d.u_ff, r, W, lam, mu)
    add("riccati_ipm (feedforward)", n_short, t, d.u_ff, s["status"], s["iterations"], d.u_ff, J_ipm, W, lam, mu, r)
    td, (u_dense, st_d, it_d) = timed(lambda: dense_qp(car, r, W, lam, mu, bounds))
    add("dense lifted QP (cvxpy + Clarabel)", n_short, td, u_dense, st_d, it_d, d.u_ff, J_ipm, W, lam, mu, r)
    # moderate: windowed OSQP and the whole sparse QP, against the interior point
    r, t, d, s = ipm(n_mod)
    t_mod = t
    W, lam, mu = np.asarray(d.report.weights.W), d.report.lam, d.report.mu
    J_ipm = cost_of(car, d.u_ff, r, W, lam, mu)
    add("riccati_ipm (feedforward)", n_mod, t, d.u_ff, s["status"], s["iterations"], d.u_ff, J_ipm, W, lam, mu, r)
    tw, dw = timed(lambda: feedforward(car, r, limits=dict(limits, qp_solver="osqp"), **kw))
    sw = dw.report.solver
    add("windowed Opti + OSQP (feedforward)", n_mod, tw, dw.u_ff, "/".join(sw["solver_status"]),
        f"{sw['windows']} windows", d.u_ff, J_ipm, W, lam, mu, r)
    for name, fn in (("whole sparse QP, Clarabel", clarabel_whole), ("whole sparse QP, OSQP", osqp_whole)):
        tc, (uc, stc, itc) = timed(lambda: fn(car, r, W, lam, mu, bounds))  # noqa: B023
        add(name, n_mod, tc, uc, stc, itc, d.u_ff, J_ipm, W, lam, mu, r)
    # full length: interior point and the unconstrained run
    r, t, d, s = ipm(N)
    W, lam, mu = np.asarray(d.report.weights.W), d.report.lam, d.report.mu
    J_ipm = cost_of(car, d.u_ff, r, W, lam, mu)
    big = add("riccati_ipm (feedforward)", N, t, d.u_ff, s["status"], s["iterations"], d.u_ff, J_ipm, W, lam, mu, r)
    big.update(check=s["check"], residuals=s["residuals"], violation_before_repair=s["violation_before_repair"],
               limits=d.report.limits.violation,
               active_samples={k: v["active_samples"][0] for k, v in d.report.limits.active.items()},
               cost_increase_relative=d.report.limits.cost_increase_relative)
    if sparse_full:
        tc, (uc, stc, itc) = timed(lambda: clarabel_whole(car, r, W, lam, mu, bounds))
        add("whole sparse QP, Clarabel", N, tc, uc, stc, itc, d.u_ff, J_ipm, W, lam, mu, r)
    tu, du = timed(lambda: feedforward(car, r, **kw), repeat)
    add("lq_tracking, no limits (feedforward)", N, tu, du.u_ff, "exact", "-", r=r, W=W, lam=lam, mu=mu)
    return rows, t_first, {"constrained_over_unconstrained_at_N": t / tu,
                           "windowed_over_ipm_at_moderate_N": tw / t_mod}


def cli_runs(runs, ts, windowed):
    problem, _, system = load_model("quarter_car_paper")
    spec = problem.target
    road = iso8608_road(road_class=spec.road_class, speed=spec.speed, length=600.0, ts=ts, seed=spec.seed,
                        taper=spec.taper)
    r, _ = lsim(system.A, system.B, system.C, system.D, road[:, None])
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    out = {"target_samples": int(r.shape[0]), "runs": runs, "times_s": {}}
    with tempfile.TemporaryDirectory(prefix="studio-bench-") as tmp:
        csv = Path(tmp) / "target_10min.csv"
        write_csv(csv, np.arange(r.shape[0]) * ts, r, columns=problem.outputs)
        files = {n: ROOT / "problems" / f"{n}.toml" for n in ("quarter_car_paper", "quarter_car_limited")}
        if windowed:
            text = files["quarter_car_limited"].read_text().replace("[feedforward.limits]", "[feedforward.limits]\n"
                                                                     "qp_solver = \"osqp\"", 1)
            files["quarter_car_limited_windowed"] = Path(tmp) / "quarter_car_limited_windowed.toml"
            files["quarter_car_limited_windowed"].write_text(text)
        times = {n: [] for n in files}
        for i in range(runs + 1):
            for name, file in files.items():
                cmd = [sys.executable, "-m", "studio.cli", "run", str(file),
                       "--no-report", "--target", str(csv), "--out", str(Path(tmp) / name)]
                t = time.perf_counter()
                subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True)
                dt = time.perf_counter() - t
                if i == 0:
                    out.setdefault("warm_up_s", {})[name] = dt
                else:
                    times[name].append(dt)
                print(f"  {'warm-up' if i == 0 else f'run {i}':8s} {name:30s} {dt:7.2f} s", flush=True)
    for name, ts_ in times.items():
        out["times_s"][name] = {"all": ts_, "min": min(ts_), "median": statistics.median(ts_), "max": max(ts_)}
    a, b = out["times_s"]["quarter_car_limited"], out["times_s"]["quarter_car_paper"]
    out["ratio_of_medians"] = a["median"] / b["median"]
    out["ratio_per_pair"] = [x / y for x, y in zip(a["all"], b["all"])]
    if windowed:
        c = out["times_s"]["quarter_car_limited_windowed"]
        out["windowed_ratio_of_medians"] = c["median"] / b["median"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="smoke test: 2,000 samples, tiny references, one repeat; writes no file unless --json")
    ap.add_argument("--samples", type=int, default=120_000)
    ap.add_argument("--dense-budget", type=float, default=20.0,
                    help="stop doubling the dense length after a solve this long (s)")
    ap.add_argument("--dense-memory", type=float, default=1.5, help="largest lifted matrices to build (GB)")
    ap.add_argument("--qp-short", type=int, default=1000, help="length of the dense QP reference")
    ap.add_argument("--qp-moderate", type=int, default=12_000, help="length of the windowed and whole-sparse rows")
    ap.add_argument("--sparse-full", action="store_true", help="also Clarabel on the whole sparse QP at full length")
    ap.add_argument("--cli", type=int, default=0, metavar="RUNS", help="time RUNS alternating `studio run` pairs")
    ap.add_argument("--cli-windowed", action="store_true", help="also the windowed OSQP in the `studio run` rotation")
    ap.add_argument("--json", help=f"where to write the results (default {RESULTS.relative_to(ROOT)}; "
                                   f"none with --quick)")
    args = ap.parse_args(argv)
    N = 2000 if args.quick else args.samples
    budget = 0.0 if args.quick else args.dense_budget  # --quick: one dense length
    n_short, n_mod = (100, 500) if args.quick else (args.qp_short, args.qp_moderate)
    n_first, repeat = (200, 1) if args.quick else (250, 3)
    load0 = os.getloadavg()

    _, shaker, _ = load_model("two_mass_shaker_nmp")
    lim_problem, car, car_system = load_model("quarter_car_limited")
    limits = lim_problem.feedforward.limits.as_mapping()
    ts = car.Ts
    cases = [
        ("stable_inversion", "NMP shaker (p = m = 1)", shaker, lambda n: shaker_target(n, ts), {}),
        ("lq_tracking", "quarter car (p = 2, m = 1)", car, lambda n: road_target(car_system, n, ts),
         dict(reg=1e-6, reg_rate=1e-5)),
    ]
    unc = unconstrained_rows(N, budget, args.dense_memory, ts, cases, n_first=n_first, repeat=repeat)
    print()
    con, t_first, ratios = constrained_rows(car, car_system, limits, ts, N, n_short, n_mod, args.sparse_full,
                                            repeat=repeat)
    cli = cli_runs(args.cli, ts, args.cli_windowed) if args.cli else None

    print(f"\nfeed-forward on {N:,} samples (Ts = {ts} s, {N * ts / 60:.1f} min), dense lifted reference at its "
          f"largest length")
    head = (f"{'method':17s} {'rig':27s} {'time':>10s} {'residual':>9s} {'dense N':>8s} {'dense s':>9s} "
            f"{'method s':>9s} {'ratio':>8s} {'agree':>8s}")
    print(head)
    print("-" * len(head))
    for row in unc:
        print(f"{row['method']:17s} {row['rig']:27s} {row['time_s']:8.3f} s {row['residual_relative']:9.1e} "
              f"{row['dense_N']:8d} {row['dense_time_s']:9.3f} {row['method_time_at_dense_N_s']:9.3f} "
              f"{row['dense_time_s'] / row['method_time_at_dense_N_s']:7.1f}x {row['agreement']:8.1e}")

    print(f"\nconstrained job: quarter car + limits {limits} (reg 1e-6, reg_rate 1e-5); agreement with the "
          f"interior point at the same N")
    head = (f"{'solver':36s} {'N':>8s} {'time':>10s} {'status':>14s} {'iter.':>12s} {'viol.':>8s} "
            f"{'du rel':>8s} {'dJ rel':>9s}")
    print(head)
    print("-" * len(head))
    for row in con:
        au = f"{row['agreement_u']:8.1e}" if "agreement_u" in row else f"{'-':>8s}"
        aj = f"{row['cost_vs_ipm']:9.1e}" if "cost_vs_ipm" in row else f"{'-':>9s}"
        print(f"{row['solver']:36s} {row['N']:8d} {row['time_s']:8.3f} s {row['status'][:14]:>14s} "
              f"{str(row['iterations']):>12s} {row['violation']:8.1e} {au} {aj}")
    big = next(r for r in con if r["N"] == N and r["solver"].startswith("riccati"))
    print(f"\nfirst call in this process (numba kernel load or compile): {t_first:.2f} s")
    print(f"interior point at N = {N:,}: {big['iterations']} iterations, re-check {big['check']}")
    print(f"constrained / unconstrained feed-forward at N = {N:,}: "
          f"{ratios['constrained_over_unconstrained_at_N']:.1f}x; windowed OSQP / interior point at "
          f"N = {n_mod:,}: {ratios['windowed_over_ipm_at_moderate_N']:.1f}x")
    if cli:
        print(f"\n`studio run --no-report --target` on {cli['target_samples']:,} samples, {args.cli} alternating "
              f"runs each after a warm-up (min / median / max):")
        for name, t in cli["times_s"].items():
            print(f"  {name:30s} {t['min']:7.2f} / {t['median']:7.2f} / {t['max']:7.2f} s")
        pr = cli["ratio_per_pair"]
        print(f"  limited / unlimited: {cli['ratio_of_medians']:.2f}x (medians), per pair {min(pr):.2f}-{max(pr):.2f}x")
        if "windowed_ratio_of_medians" in cli:
            print(f"  windowed OSQP limited / unlimited: {cli['windowed_ratio_of_medians']:.2f}x (medians)")

    import casadi
    import numba

    res = {
        "samples": N, "Ts": ts, "quick": bool(args.quick),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
                    "casadi": casadi.__version__, "numba": numba.__version__,
                    "load_average_start": list(load0), "load_average_end": list(os.getloadavg())},
        "unconstrained": unc,
        "constrained": {"limits": limits, "rows": con, "first_call_s": t_first, "ratios": ratios},
        "cli": cli,
    }
    if args.json is None and args.quick:
        return
    path = Path(args.json or RESULTS)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1, default=float) + "\n")
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
