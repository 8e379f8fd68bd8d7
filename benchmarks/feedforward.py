"""Benchmark of studio.feedforward: a 10-minute target at 200 Hz (120,000 samples) for each method, and the
ratio against the dense lifted solution (methods.md §4.2) at the largest length the dense one can do here.

    python benchmarks/feedforward.py            # full run (a few minutes on 2 cores)
    python benchmarks/feedforward.py --quick    # 12,000 samples, small dense lengths (smoke test)

Rigs: the NMP two-mass shaker (problems/two_mass_shaker_nmp.toml, square -> stable inversion), the paper's
quarter car (problems/quarter_car_paper.toml, p > m -> LQ tracking with drive and drive-rate regularisation)
and the same with the actuator limits of problems/quarter_car_limited.toml (constrained QP over windows).
Targets: a random table displacement (2-30 Hz) with quiet lead-in / lead-out for the shaker; an ISO 8608
class C road at 20 m/s driven through the *system* for the quarter car.

The dense reference builds the lifted matrix G (G_ij = C A^(i-j-1) B) and solves the stacked least squares
(numpy lstsq) or, with limits, the dense QP with cvxpy + Clarabel. Its length doubles from 250 until one
solve takes longer than --dense-budget seconds or the matrices would exceed --dense-memory GB.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studio import pipeline  # noqa: E402
from studio.feedforward import feedforward  # noqa: E402
from studio.lti import lsim  # noqa: E402
from studio.problem import load_problem  # noqa: E402
from studio.signals import iso8608_road  # noqa: E402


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


def dense_ls(plant, r, W, lam, mu):
    N, p = r.shape
    m = plant.B.shape[1]
    G = lifted(plant, N)
    ev, V = np.linalg.eigh(W)
    Wh = (V * np.sqrt(np.maximum(ev, 0))) @ V.T
    Wb = np.kron(np.eye(N), Wh)
    D = np.eye(N * m) - np.eye(N * m, k=-m)
    M = np.vstack([Wb @ G, math.sqrt(lam) * np.eye(N * m), math.sqrt(mu) * D])
    rhs = np.concatenate([Wb @ r.reshape(-1), np.zeros(2 * N * m)])
    return np.linalg.lstsq(M, rhs, rcond=None)[0].reshape(N, m)


def dense_qp(plant, r, W, lam, mu, limits):
    import cvxpy as cp

    N, p = r.shape
    G = lifted(plant, N)
    ev, V = np.linalg.eigh(W)
    Wh = (V * np.sqrt(np.maximum(ev, 0))) @ V.T
    Wb = np.kron(np.eye(N), Wh)
    u = cp.Variable(N)
    du = cp.hstack([u[0:1], u[1:] - u[:-1]])
    dd = cp.hstack([u[0:1], u[1:2] - 2 * u[0:1], u[2:] - 2 * u[1:-1] + u[:-2]])
    Ts = plant.Ts
    cons = [cp.abs(u) <= limits["displacement"], cp.abs(du) <= limits["velocity"] * Ts,
            cp.abs(dd) <= limits["acceleration"] * Ts**2]
    obj = cp.sum_squares((Wb @ G) @ u - Wb @ r.reshape(-1)) + lam * cp.sum_squares(u) + mu * cp.sum_squares(du)
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    return np.asarray(u.value).reshape(N, 1)


def timed(fn, repeat=1):
    best, out = math.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def relerr(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="12,000 samples and a small dense budget")
    ap.add_argument("--samples", type=int, default=120_000)
    ap.add_argument("--dense-budget", type=float, default=20.0, help="stop doubling the dense length after a solve this long (s)")
    ap.add_argument("--dense-memory", type=float, default=1.5, help="largest lifted matrices to build (GB)")
    args = ap.parse_args(argv)
    N = 12_000 if args.quick else args.samples
    budget = 2.0 if args.quick else args.dense_budget

    _, shaker, _ = load_model("two_mass_shaker_nmp")
    lim_problem, car, car_system = load_model("quarter_car_limited")
    limits = lim_problem.feedforward.limits.as_mapping()
    ts = car.Ts
    cases = [
        ("stable_inversion", "NMP shaker (p = m = 1)", shaker, lambda n: shaker_target(n, ts), {}),
        ("lq_tracking", "quarter car (p = 2, m = 1)", car, lambda n: road_target(car_system, n, ts),
         dict(reg=1e-6, reg_rate=1e-5)),
        ("constrained_qp", "quarter car + limits", car, lambda n: road_target(car_system, n, ts),
         dict(reg=1e-6, reg_rate=1e-5, limits=limits)),
    ]
    rows = []
    for method, rig, plant, target, kw in cases:
        r = target(N)
        reps = 1 if method == "constrained_qp" else 3
        t_big, drv = timed(lambda: feedforward(plant, r, method=method, **kw), reps)
        rep = drv.report
        # dense reference at growing lengths
        n_d, t_d, t_m, agree = 0, math.nan, math.nan, math.nan
        n_try = 250
        while True:
            p, m = plant.C.shape[0], plant.B.shape[1]
            rows_needed = n_try * (p + 2 * m)
            gb = 8 * rows_needed * n_try * m / 1e9 * (3 if method != "constrained_qp" else 6)
            if gb > args.dense_memory:
                break
            rs = target(n_try)
            t1, small = timed(lambda: feedforward(plant, rs, method=method, **kw))
            W = np.asarray(small.report["weights"]["W"])
            if method == "stable_inversion":
                g = small.report["peak_gain"]
                fn = lambda: dense_ls(plant, rs, W, 1e-14 * g * g, 0.0)  # noqa: E731
            elif method == "lq_tracking":
                fn = lambda: dense_ls(plant, rs, W, small.report["lam"], small.report["mu"])  # noqa: E731
            else:
                fn = lambda: dense_qp(plant, rs, W, small.report["lam"], small.report["mu"], limits)  # noqa: E731
            t2, u_ref = timed(fn)
            n_d, t_d, t_m = n_try, t2, t1
            k = n_try - 1 if method == "stable_inversion" else n_try  # last sample: held-target extension
            agree = relerr(small.u_ff[:k], u_ref[:k])
            print(f"  {method:17s} dense N = {n_try:6d}: dense {t2:8.3f} s, method {t1:7.3f} s, "
                  f"agreement {agree:.1e}", flush=True)
            if t2 > budget:
                break
            n_try *= 2
        rows.append((method, rig, t_big, rep, n_d, t_d, t_m, agree))

    print()
    print(f"feed-forward on {N:,} samples (Ts = {ts} s, {N * ts / 60:.1f} min), dense lifted reference at its largest length")
    head = (f"{'method':17s} {'rig':27s} {'time ' + format(N, ','):>14s} {'target':>8s} {'residual':>9s} "
            f"{'dense N':>8s} {'dense s':>9s} {'method s':>9s} {'ratio':>8s} {'agree':>8s}")
    print(head)
    print("-" * len(head))
    target_s = {"stable_inversion": 1.0, "lq_tracking": 2.0, "constrained_qp": 60.0}
    for method, rig, t_big, rep, n_d, t_d, t_m, agree in rows:
        res = max(rep["residual"]["relative"])
        print(f"{method:17s} {rig:27s} {t_big:12.3f} s {'<' + format(target_s[method], 'g') + ' s':>8s} {res:9.1e} "
              f"{n_d:8d} {t_d:9.3f} {t_m:9.3f} {t_d / t_m:7.1f}x {agree:8.1e}")
    extra = rows[2][3]
    lim = extra["limits"]
    print(f"\nconstrained_qp: {extra['solver']['windows']} windows of {extra['solver']['window']} + "
          f"{extra['solver']['preview']} preview samples ({extra['solver']['qp_solver']}); limits cost: residual "
          f"{lim['residual_relative_unconstrained']} -> {lim['residual_relative_constrained']} (relative, per output)")


if __name__ == "__main__":
    main()
