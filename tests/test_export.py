"""Controller export: controller.json reloads into the same doubles; the CasADi step function is the LTI law;
the C sources compile with ``cc`` and replay a random error sequence like the NumPy simulation, to rounding."""

import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from studio.errors import DimensionError, ProblemError
from studio.export import export_controller, read_controller_json, signal_names, step_function
from studio.simulate import lsim
from studio.smc import Controller, build_controller, surface_from_S
from studio.structure import canonical_form

CC = shutil.which("cc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler 'cc' on this machine")


@dataclass(frozen=True)
class WithAntiWindup(Controller):
    """A controller with the optional anti-windup input matrix Baw (nc, m)."""

    Baw: np.ndarray | None = None


def _quarter_car_controllers(quarter_car_plants):
    model, _ = quarter_car_plants
    cf = canonical_form(model.A, model.B, model.C)
    surf = surface_from_S(cf, [[0.123, 0.00058]], model.C, model.B)
    Phi = np.array([[0.4]])
    return model, {k: build_controller(k, cf, surf, Phi, Ts=model.Ts) for k in ("smc", "smc_de", "smc_seo")}


def _random_aw_controller(seed=0, nc=4, p=3, m=2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((nc, nc))
    A *= 0.95 / np.max(np.abs(np.linalg.eigvals(A)))
    return WithAntiWindup(kind="mimo_aw", Ak=A, Bk=rng.standard_normal((nc, p)), Ck=rng.standard_normal((m, nc)),
                          Dk=rng.standard_normal((m, p)), Ts=0.002, S=rng.standard_normal((m, p)), Phi=0.3 * np.eye(m),
                          L=rng.standard_normal((nc, m)), Baw=rng.standard_normal((nc, m)))


def _names(ctrl):
    m, p = ctrl.Dk.shape
    return [f"y{i}" for i in range(p)], [f"u{i}" for i in range(m)]


def _step_loop(ctrl, e, du=None):
    """The law written out sample by sample (module doc of studio.export)."""
    x = np.zeros(ctrl.Ak.shape[0])
    out = []
    for k in range(e.shape[0]):
        out.append(ctrl.Ck @ x + ctrl.Dk @ e[k])
        x = ctrl.Ak @ x + ctrl.Bk @ e[k] + (0 if du is None else ctrl.Baw @ du[k])
    return np.array(out)


# ------------------------------------------------------------------------------------------------------ JSON


@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo"])
def test_json_reloads_same_matrices(quarter_car_plants, tmp_path, kind):
    model, ctrls = _quarter_car_controllers(quarter_car_plants)
    c = ctrls[kind]
    ex = export_controller(c, tmp_path, output_names=model.output_names, input_names=model.input_names)
    assert ex.folder == tmp_path / kind and ex.json.is_file()
    back = read_controller_json(ex.json)
    for k in ("Ak", "Bk", "Ck", "Dk", "S", "Phi"):
        assert np.array_equal(getattr(back, k), getattr(c, k)) and getattr(back, k).shape == getattr(c, k).shape
    assert (back.L is None) == (c.L is None) and (c.L is None or np.array_equal(back.L, c.L))
    assert back.Baw is None and back.kind == kind and back.Ts == c.Ts and back.nc == c.nc
    assert back.input_names == ("e_body_velocity", "e_body_acceleration")
    assert back.output_names == ("u_fb_x_0",) and back.plant_inputs == model.input_names
    assert back.state_names == tuple(f"xc{i}" for i in range(c.nc))


def test_json_with_antiwindup(tmp_path):
    c = _random_aw_controller()
    yn, un = _names(c)
    back = read_controller_json(export_controller(c, tmp_path, output_names=yn, input_names=un).json)
    assert np.array_equal(back.Baw, c.Baw) and np.array_equal(back.L, c.L)


def test_json_tampering_is_refused(quarter_car_plants, tmp_path):
    model, ctrls = _quarter_car_controllers(quarter_car_plants)
    ex = export_controller(ctrls["smc_de"], tmp_path, output_names=model.output_names, input_names=model.input_names)
    doc = json.loads(ex.json.read_text())
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc | {"format": "other/2"}))
    with pytest.raises(ProblemError, match="not a studio controller file"):
        read_controller_json(bad)
    bad.write_text(json.dumps(doc | {"Bk": doc["Bk"][:1]}))
    with pytest.raises(DimensionError, match="Bk"):
        read_controller_json(bad)
    bad.write_text("{")
    with pytest.raises(ProblemError, match="not JSON"):
        read_controller_json(bad)


def test_names_agree_with_to_control(quarter_car_plants):
    model, ctrls = _quarter_car_controllers(quarter_car_plants)
    c = ctrls["smc_seo"]
    sys = c.to_control(output_names=model.output_names, input_names=model.input_names)
    inputs, outputs, states = signal_names(output_names=model.output_names, input_names=model.input_names, nc=c.nc)
    assert (tuple(sys.input_labels), tuple(sys.output_labels), tuple(sys.state_labels)) == (inputs, outputs, states)


# --------------------------------------------------------------------------------------------- step function


def test_step_function_is_the_law():
    c = _random_aw_controller(seed=1)
    f = step_function(c)
    rng = np.random.default_rng(2)
    for _ in range(5):
        x, e, du = rng.standard_normal(c.nc), rng.standard_normal(3), rng.standard_normal(2)
        u, xn = (np.asarray(v).ravel() for v in f(x, e, du))
        assert np.allclose(u, c.Ck @ x + c.Dk @ e, rtol=1e-14, atol=1e-14)
        assert np.allclose(xn, c.Ak @ x + c.Bk @ e + c.Baw @ du, rtol=1e-14, atol=1e-14)
    assert f.name_in() == ["state", "e_y", "du"] and f.name_out() == ["u_fb", "state_next"]


@pytest.mark.parametrize(
    "change, exc, match",
    [
        (dict(kind="smc-de"), ProblemError, "cannot name a C function"),
        (dict(Baw=np.ones((3, 2))), DimensionError, "Baw"),
        (dict(Ak=np.full((4, 4), np.nan)), DimensionError, "NaN"),
    ],
)
def test_bad_controllers(tmp_path, change, exc, match):
    c = _random_aw_controller()
    fields = {k: getattr(c, k) for k in ("kind", "Ak", "Bk", "Ck", "Dk", "Ts", "S", "Phi", "L", "Baw")} | change

    @dataclass
    class Plain:  # no __post_init__ checks, to reach the export's own
        kind: str
        Ak: np.ndarray
        Bk: np.ndarray
        Ck: np.ndarray
        Dk: np.ndarray
        Ts: float
        S: np.ndarray
        Phi: np.ndarray
        L: np.ndarray
        Baw: np.ndarray

    with pytest.raises(exc, match=match):
        export_controller(Plain(**fields), tmp_path, output_names=["a", "b", "c"], input_names=["u", "v"])
    assert os.listdir(tmp_path) == []


def test_bad_names(tmp_path):
    c = _random_aw_controller()
    with pytest.raises(DimensionError, match="2 names given, the controller has 3"):
        export_controller(c, tmp_path, output_names=["a", "b"], input_names=["u", "v"])
    with pytest.raises(ProblemError, match="repeat"):
        export_controller(c, tmp_path, output_names=["a", "a", "b"], input_names=["u", "v"])
    with pytest.raises(ProblemError, match="usable signal name"):
        export_controller(c, tmp_path, output_names=["a", "b", "c*/"], input_names=["u", "v"])


def test_foreign_c_files_are_refused(tmp_path):
    c = _random_aw_controller()
    (tmp_path / "mimo_aw").mkdir()
    (tmp_path / "mimo_aw" / "main.c").write_text("int main(void) { return 0; }\n")
    with pytest.raises(ProblemError, match=r"other C files \['main.c'\]"):
        export_controller(c, tmp_path, output_names=["a", "b", "c"], input_names=["u", "v"])
    assert sorted(os.listdir(tmp_path / "mimo_aw")) == ["main.c"]


def test_export_again_replaces(tmp_path):
    c = _random_aw_controller()
    ex1 = export_controller(c, tmp_path, output_names=["a", "b", "c"], input_names=["u", "v"])
    ex2 = export_controller(c, tmp_path, output_names=["a", "b", "c"], input_names=["u", "v"])
    assert ex1 == ex2 and sorted(os.listdir(tmp_path)) == ["mimo_aw"]  # no temporary folder left
    assert sorted(p.name for p in ex2.folder.iterdir()) == sorted(
        ["controller.json", "controller.h", "controller.c", "replay.c", "studio_mimo_aw_law.c", "studio_mimo_aw_law.h"])


# ----------------------------------------------------------------------------------------------- C, compiled


def _build(folder: Path, exe: Path):
    # the documented command, through the shell so that the glob is the user's
    cmd = f"cc -O2 -o '{exe}' '{folder}'/*.c -lm"
    r = subprocess.run(["sh", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def _replay(exe: Path, e: np.ndarray, tmp_path: Path) -> np.ndarray:
    src = tmp_path / "e.txt"
    src.write_text("\n".join(" ".join(map(repr, row)) for row in e.tolist()) + "\n")
    with src.open() as fh:
        r = subprocess.run([str(exe)], stdin=fh, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return np.array([[float(v) for v in line.split()] for line in r.stdout.splitlines()])


@needs_cc
@pytest.mark.parametrize("kind", ["smc", "smc_de", "smc_seo", "mimo_aw"])
def test_replay_equals_numpy(quarter_car_plants, tmp_path, kind):
    if kind == "mimo_aw":
        c = _random_aw_controller(seed=3)
        yn, un = _names(c)
    else:
        model, ctrls = _quarter_car_controllers(quarter_car_plants)
        c, yn, un = ctrls[kind], model.output_names, model.input_names
    ex = export_controller(c, tmp_path / "out", output_names=yn, input_names=un)
    exe = tmp_path / "replay"
    _build(ex.folder, exe)
    rng = np.random.default_rng(7)
    N, p = 3000, c.Dk.shape[1]
    e = rng.standard_normal((N, p)) * np.logspace(-2, 1, p)[None, :]
    u_c = _replay(exe, e, tmp_path)
    u_np, _ = lsim(c.Ak, c.Bk, c.Ck, c.Dk, e)  # the package's LTI simulator
    u_loop = _step_loop(c, e)  # and the law sample by sample
    assert u_c.shape == u_np.shape == (N, c.Dk.shape[0])
    scale = np.max(np.abs(u_np))
    assert np.max(np.abs(u_c - u_np)) <= 1e-12 * scale
    assert np.max(np.abs(u_c - u_loop)) <= 1e-12 * scale


@needs_cc
def test_replay_rejects_bad_rows(tmp_path):
    c = _random_aw_controller()
    ex = export_controller(c, tmp_path / "out", output_names=["a", "b", "c"], input_names=["u", "v"])
    exe = tmp_path / "replay"
    _build(ex.folder, exe)
    ok = subprocess.run([str(exe)], input="1 2 3\n\n4 5 6\n", capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and len(ok.stdout.splitlines()) == 2
    for text, match in (("1 2\n", "has 2 numbers, expected 3"), ("1 2 x\n", "is not a number")):
        r = subprocess.run([str(exe)], input=text, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and match in r.stderr


@needs_cc
def test_hand_written_c_is_clean_c99(tmp_path):
    c = _random_aw_controller()
    ex = export_controller(c, tmp_path / "out", output_names=["a", "b", "c"], input_names=["u", "v"])
    for name in ("controller.c", "replay.c"):
        r = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-c", str(ex.folder / name),
                            "-o", str(tmp_path / (name + ".o"))], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr


ANTIWINDUP_MAIN = r"""
#include <stdio.h>
#include "controller.h"
/* rows of P errors then M anti-windup inputs du -> rows of M outputs, through output() and update() */
int main(void) {
  studio_mimo_aw_t c;
  double e[STUDIO_MIMO_AW_P], du[STUDIO_MIMO_AW_M], u[STUDIO_MIMO_AW_M];
  int j;
  if (studio_mimo_aw_init(&c)) return 3;
  if (studio_mimo_aw_update(&c, 0) != 3) return 4;  /* update before output is refused */
  for (;;) {
    for (j = 0; j < STUDIO_MIMO_AW_P; j++) if (scanf("%lf", &e[j]) != 1) return 0;
    for (j = 0; j < STUDIO_MIMO_AW_M; j++) if (scanf("%lf", &du[j]) != 1) return 5;
    if (studio_mimo_aw_output(&c, e, u)) return 6;
    if (studio_mimo_aw_update(&c, du)) return 7;
    for (j = 0; j < STUDIO_MIMO_AW_M; j++) printf(j ? " %.17g" : "%.17g", u[j]);
    printf("\n");
  }
}
"""


@needs_cc
def test_antiwindup_update_in_c(tmp_path):
    c = _random_aw_controller(seed=4)
    ex = export_controller(c, tmp_path / "out", output_names=["a", "b", "c"], input_names=["u", "v"])
    main = tmp_path / "aw_main.c"
    main.write_text(ANTIWINDUP_MAIN)
    exe = tmp_path / "aw"
    srcs = [str(ex.folder / "controller.c"), str(ex.folder / "studio_mimo_aw_law.c"), str(main)]
    r = subprocess.run([CC, "-O2", "-I", str(ex.folder), "-o", str(exe), *srcs, "-lm"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rng = np.random.default_rng(5)
    N = 1000
    e, du = rng.standard_normal((N, 3)), rng.standard_normal((N, 2))
    u_c = _replay(exe, np.hstack([e, du]), tmp_path)
    u_ref = _step_loop(c, e, du)
    assert np.max(np.abs(u_c - u_ref)) <= 1e-12 * np.max(np.abs(u_ref))
    # du matters: without it the answer differs by O(1)
    assert np.max(np.abs(u_c - _step_loop(c, e))) > 1e-2
