"""Run-to-run learning (studio.learning) and `studio iterate`: the learning step against the lifted dense
least-squares solution, the convergence gain against the singular values of the lifted map, the iteration
on an exactly known plant down to the noise floor, and bad responses (exit 2, nothing written)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import PROBLEMS

from studio import learning
from studio.cli import main
from studio.io.drive import write_signal_csv
from studio.problem import load_problem

PAPER = PROBLEMS / "quarter_car_paper.toml"
ALL = (0.0, 1e9)  # a learning band holding every frequency: the Q-filter is the identity


@pytest.fixture(scope="module")
def paper():
    from studio import pipeline as P

    prob = load_problem(PAPER)
    sp = P.plant_of(prob)
    model, system = P.plants_of(prob, sp)
    r = np.asarray(P.target_of(prob, system).r)
    design = P.design_of(prob, model)
    return prob, sp, model, system, r, design


def _lifted(loop: learning.LoopModel, N: int) -> np.ndarray:
    """The lifted map (N p, N m) of the loop from rest: block Toeplitz of its Markov parameters."""
    p, m = loop.p, loop.m
    T = np.zeros((N * p, N * m))
    h = [np.zeros((p, m))]
    Ak = np.eye(loop.A.shape[0])
    for _ in range(1, N):
        h.append(loop.C @ Ak @ loop.B)
        Ak = loop.A @ Ak
    for i in range(N):
        for j in range(i + 1):
            T[i * p:(i + 1) * p, j * m:(j + 1) * m] = h[i - j]
    return T


def test_filter_of_the_whole_band_is_the_identity():
    x = np.random.default_rng(0).standard_normal((300, 2))
    assert np.allclose(learning.band_limit(x, 0.005, ALL), x, atol=1e-12)
    F = learning.q_filter(np.array([1.0, 10.0, 20.0, 22.0, 80.0]), (5.0, 20.0))  # edges span 2^(1/4)
    assert F[0] == 0 and F[1] == 1 and F[2] == 1 and 0 < F[3] < 1 and F[4] == 0


def test_learning_step_equals_the_lifted_least_squares(paper):
    prob, sp, model, system, r, design = paper
    N = 150
    K = design.controllers["smc_de"]
    loop = learning.loop_model(model, K)
    rng = np.random.default_rng(1)
    u = rng.standard_normal((N, 1)) * 0.01
    y = r[:N] + rng.standard_normal((N, 2)) * 0.01 * r[:N].std(axis=0)
    Q = np.diag(1 / np.var(r[:N], axis=0))
    step = learning.learning_step(loop, u, y, r[:N], Q=Q, reg=1e-4, band=ALL)
    T = _lifted(loop, N)
    Wh = np.kron(np.eye(N), np.sqrt(Q))
    e = (r[:N] - y).ravel()
    A = np.vstack([Wh @ T, np.sqrt(step.lam) * np.eye(N)])
    b = np.concatenate([Wh @ e, np.zeros(N)])
    du = np.linalg.lstsq(A, b, rcond=None)[0]
    assert np.allclose(np.asarray(step.du).ravel(), du, rtol=1e-6, atol=1e-9 * np.abs(du).max())
    assert np.allclose(np.asarray(step.y_pred), y + (T @ du).reshape(N, 2), atol=1e-9)


def _oscillator(fn, zeta, ts=0.005):
    """A resonance at ``fn`` Hz, position and velocity measured (no zero at z = 1, unlike the quarter car,
    whose gain tends to 1 towards 0 Hz where no record of finite length resolves it)."""
    from studio.discretize import zoh

    w = 2 * np.pi * fn
    A, B = zoh(np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]), np.array([[0.0], [w * w]]), ts)
    return learning.LoopModel(A=A, B=B, C=np.eye(2), Ts=ts)


def test_convergence_gain_against_the_lifted_singular_values():
    model, true = _oscillator(5.0, 0.2), _oscillator(5.6, 0.15)  # the true resonance 12 % higher, less damped
    Q = np.diag([1.0, 1 / (2 * np.pi * 5) ** 2])
    c = learning.convergence(model, [true], Q=Q, reg=1e-2, band=ALL)
    N = 800
    # the drive u[0..N-2] to the outputs y[1..N-1] (u[N-1] reaches no output of the record: a column of zeros)
    That, Ttrue = _lifted(model, N)[2:, :-1], _lifted(true, N)[2:, :-1]
    Ql = np.kron(np.eye(N - 1), Q)
    L = np.linalg.solve(That.T @ Ql @ That + c.lam * np.eye(N - 1), That.T @ Ql)
    s = np.linalg.svd(np.eye(N - 1) - L @ Ttrue, compute_uv=False)
    # the lifted map's largest singular value tends to the largest gain over frequency as N grows (0.9528 at
    # N = 800, 0.9597 at 1600, against 0.9622 on the grid, at 5.66 Hz)
    assert s[0] == pytest.approx(c.worst_gain, rel=0.02)
    assert c.holds and c.worst_gain < 1


def test_iteration_on_an_exactly_known_plant_reaches_the_noise_floor(paper):
    prob, sp, model, system, r, design = paper
    from studio.simulate import simulate

    K = design.controllers["smc"]
    ml = learning.loop_model(system, K)  # the rig is the model: nothing to correct
    noise = np.array([7e-5, 4e-4])
    Q = np.diag(1 / np.var(r, axis=0))
    c = learning.choose_reg(ml, [ml], Q=Q, band=ALL)
    assert c.holds
    u = np.zeros((r.shape[0], 1))
    errs = []
    for k in range(6):
        clean = np.asarray(simulate(system, K, u, r).y)
        errs.append(np.sqrt(np.mean((clean - r) ** 2, axis=0)))
        y = clean + np.random.default_rng(k).standard_normal(r.shape) * noise
        u = np.asarray(learning.learning_step(ml, u, y, r, Q=Q, reg=c.reg, band=ALL).u_next)
    errs = np.array(errs)
    assert np.all(errs[0] > 10 * noise)  # the feed-forward-free first run is far from the target
    # one update reaches the noise floor (what is left is the previous run's noise, learned), and five more
    # neither leave it nor drift
    assert np.all(errs[1:] <= 1.5 * noise)
    assert np.all(errs[1:].max(axis=0) <= 1.2 * errs[1])


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory, paper):
    from studio.pipeline import run
    from studio.report import write_results

    prob = paper[0]
    out = tmp_path_factory.mktemp("run") / "qc"
    write_results(run(prob), out)
    return out


def _response(paper, folder, *, scale=1.0, seed=0):
    from studio.pipeline import previous_run
    from studio.simulate import simulate

    prob, sp, model, system, r, design = paper
    _, u, law, K = previous_run(prob, folder)
    y = np.asarray(simulate(system, K, u, r).y) * scale
    return y + np.random.default_rng(seed).standard_normal(y.shape) * np.array([7e-5, 4e-4])


def test_studio_iterate_writes_the_next_drive(paper, run_folder, tmp_path, capsys):
    prob = paper[0]
    resp = write_signal_csv(tmp_path / "resp.csv", _response(paper, run_folder), names=list(prob.outputs), ts=prob.ts)
    out = tmp_path / "it1"
    assert main(["iterate", str(PAPER), "--previous", str(run_folder), "--response", str(resp), "--out", str(out),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "learning update 1" in text and "monotone over the box" in text
    d = json.loads((out / "results.json").read_text())
    it = d["iteration"]
    assert it["index"] == 1 and it["law"] in ("smc", "smc_de", "smc_seo")
    assert set(it["measured"]) == set(prob.outputs) and it["convergence"]["statement"]
    assert {"drive.csv", "drive.tim", "predicted_response.csv", "iteration.png"} <= set(d["files"])
    # the folder is itself a valid --previous: the next update is number 2
    resp2 = write_signal_csv(tmp_path / "resp2.csv", _response(paper, out, seed=1), names=list(prob.outputs),
                             ts=prob.ts)
    assert main(["iterate", str(PAPER), "--previous", str(out), "--response", str(resp2), "--out",
                 str(tmp_path / "it2"), "--quiet"]) == 0
    assert json.loads((tmp_path / "it2" / "results.json").read_text())["iteration"]["index"] == 2


def test_studio_iterate_refuses_bad_responses(paper, run_folder, tmp_path, capsys):
    from studio import pipeline as P
    from studio.simulate import simulate

    prob, sp, model, system, r, design = paper
    names = list(prob.outputs)
    y = _response(paper, run_folder)
    bad = {
        "channels": write_signal_csv(tmp_path / "channels.csv", y, names=["a", "b"], ts=prob.ts),
        "ts": write_signal_csv(tmp_path / "ts.csv", y, names=names, ts=2 * prob.ts),
        "short": write_signal_csv(tmp_path / "short.csv", y[:-100], names=names, ts=prob.ts),
    }
    text = write_signal_csv(tmp_path / "nan.csv", y, names=names, ts=prob.ts).read_text().splitlines()
    text[50] = ",".join(text[50].split(",")[:2] + ["nan"])
    (tmp_path / "nan.csv").write_text("\n".join(text) + "\n")
    bad["nan"] = tmp_path / "nan.csv"
    # the response of another test: the drive of another road (another seed) played with the law tracking it
    import dataclasses

    other = dataclasses.replace(prob, target=dataclasses.replace(prob.target, seed=7))
    r7 = np.asarray(P.target_of(other, system).r)
    _, _, _, K = P.previous_run(prob, run_folder)
    u7 = np.asarray(P.drive_of(other, model, r7).u_ff)
    bad["another drive"] = write_signal_csv(tmp_path / "other.csv", np.asarray(simulate(system, K, u7, r7).y),
                                            names=names, ts=prob.ts)
    for why, f in bad.items():
        out = tmp_path / f"out-{why.replace(' ', '_')}"
        assert main(["iterate", str(PAPER), "--previous", str(run_folder), "--response", str(f), "--out", str(out),
                     "--quiet"]) == 2, why
        err = capsys.readouterr().err
        assert "error:" in err and "Traceback" not in err, why
        assert not out.exists(), why
    # a folder of another problem, and a drive edited after the run
    tampered = tmp_path / "tampered"
    tampered.mkdir()
    for f in ("results.json", "drive.csv"):
        (tampered / f).write_bytes((run_folder / f).read_bytes())
    (tampered / "drive.csv").write_text((tampered / "drive.csv").read_text().replace("0.0", "0.1", 5))
    assert main(["iterate", str(PAPER), "--previous", str(tampered), "--response", str(tmp_path / "ts.csv"),
                 "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "edited or replaced" in capsys.readouterr().err
    assert main(["iterate", str(PROBLEMS / "quarter_car_rig.toml"), "--previous", str(run_folder), "--response",
                 str(tmp_path / "ts.csv"), "--out", str(tmp_path / "y"), "--quiet"]) == 2
    assert "another problem file" in capsys.readouterr().err
