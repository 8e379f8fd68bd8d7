"""Every command on a table of bad inputs: each ends with its documented exit code (2 bad input, 1 a check
that ran and failed, 3 a design that cannot be met), one message that says what is wrong, no traceback, and
no output folder. Categories: problem file (syntax, schema, values, physics, structure), target and record
files, options, output folder, certificates."""

from __future__ import annotations

import json
import os
import re
import tomllib

import numpy as np
import pytest
import tomli_w
from conftest import PROBLEMS

from studio.cli import main

PAPER = PROBLEMS / "quarter_car_paper.toml"
BASE = tomllib.loads(PAPER.read_text())
HEAD = "t,body_velocity,body_acceleration\n"


def _rows(n=200, ts=0.005):
    k = np.arange(n)
    return "".join(f"{t:.6g},{a:.6f},{b:.6f}\n" for t, a, b in zip(k * ts, np.sin(k / 7), np.cos(k / 5)))


def _problem(tmp, edit=None, text=None):
    """A copy of the paper problem, edited by ``edit(data)``, written to tmp/p.toml."""
    path = tmp / "p.toml"
    if text is not None:
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        return path
    data = json.loads(json.dumps(BASE))
    if edit is not None:
        edit(data)
    path.write_text(tomli_w.dumps(data))
    return path


def _set(section, key, value):
    def edit(d):
        node = d
        for s in section.split("."):
            node = node.setdefault(s, {})
        if value is None:
            node.pop(key, None)
        else:
            node[key] = value
    return edit


def _csv(tmp, text, name="t.csv"):
    p = tmp / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


def _run(tmp, edit=None, *extra, text=None):
    return ["run", str(_problem(tmp, edit, text)), "--out", str(tmp / "out"), "--no-report", "--quiet", *extra]


def _target(tmp, text):
    return ["run", str(PAPER), "--target", str(_csv(tmp, text)), "--out", str(tmp / "out"), "--no-report", "--quiet"]


def _matrix_plant(d, A=None, B=None, C=None):
    d["plant"].pop("builder")
    d["plant"]["states"] = ["x_c", "x_w", "xdot_c", "xdot_w"]
    d["plant"]["inputs"] = ["x_0"]
    d["plant"]["A"] = A or [[0, 0, 1, 0], [0, 0, 0, 1], ["-c_c/m_c", "c_c/m_c", "-d_c/m_c", "d_c/m_c"],
                            ["c_c/m_w", "-(c_c + c_w)/m_w", "d_c/m_w", "-d_c/m_w"]]
    d["plant"]["B"] = B or [[0], [0], [0], ["c_w/m_w"]]
    d["plant"]["C"] = C or [[0, 0, 1, 0], ["-c_c/m_c", "c_c/m_c", "-d_c/m_c", "d_c/m_c"]]


def _record(tmp, cols, data):
    text = ",".join(cols) + "\n" + "".join(",".join(f"{v:.8g}" for v in row) + "\n" for row in data)
    return _csv(tmp, text, "rec.csv")


def _noise_record(tmp, n=3000, const_input=False, names=("t", "x_0", "body_velocity")):
    rng = np.random.default_rng(0)
    t = np.arange(n) * 0.005
    u = np.ones(n) if const_input else rng.standard_normal(n)
    y = np.convolve(u, np.ones(4) / 4, "same") + 0.01 * rng.standard_normal(n)
    return _record(tmp, names, np.c_[t, u, y])


def _sparse(tmp, name, head: bytes, size: int):
    """A file of ``size`` bytes that starts with ``head`` and takes no disk space (a sparse file)."""
    p = tmp / name
    with p.open("wb") as fh:
        fh.write(head)
        fh.truncate(size)
    return p


def _rpc(tmp, samples=None, size=None, name="t.rsp"):
    """A small RPC III target whose header announces ``samples`` samples, or which is ``size`` bytes long."""
    from studio.io.rpc3 import write_rpc3

    p = write_rpc3(tmp / name, np.zeros((1000, 2)), names=["body_velocity", "body_acceleration"],
                   units=["m/s", "m/s^2"], ts=0.005)
    raw = bytearray(p.read_bytes())
    if samples is not None:
        for key, value in ((b"SAMPLES", samples), (b"FRAMES", -(-samples // 2048))):
            i = raw.index(key.ljust(32, b"\0"))
            raw[i + 32:i + 128] = str(value).encode().ljust(96, b"\0")
    p.write_bytes(bytes(raw))
    if size is not None:
        with p.open("r+b") as fh:
            fh.truncate(size)
    return p


def _sweep(tmp, *opts):
    return ["sweep", str(PAPER), "--scheduler", "serial", "--out", str(tmp / "out"), "--no-progress", *opts]


def _digits(n):
    return int("9" * n)


def _cert_file(tmp, name, edit):
    data = json.loads(VALID_CERT.read_text())
    edit(data)
    from studio.certificate import issue

    data = issue({k: v for k, v in data.items() if k not in ("format", "digest")}) if name != "raw" else data
    p = tmp / "c.json"
    p.write_text(json.dumps(data))
    return p


@pytest.fixture(scope="module", autouse=True)
def valid_certificate(tmp_path_factory):
    global VALID_CERT
    out = tmp_path_factory.mktemp("cert")
    assert main(["certify", str(PAPER), "--kinds", "smc", "--no-gamma", "--out", str(out), "--quiet"]) == 0
    VALID_CERT = out / "certificate.json"
    return VALID_CERT


VALID_CERT = None
LONG_SUM = "+".join(["m_w"] * 3000)
_SHAKER_TARGET = PROBLEMS / "two_mass_shaker_target.csv"
SHAKER_WITH_SMC = ((PROBLEMS / "two_mass_shaker_nmp.toml").read_text().replace("kinds = []", 'kinds = ["smc"]')
                   .replace('file = "two_mass_shaker_target.csv"', f'file = "{_SHAKER_TARGET}"'))
R = 2  # bad input
F = 1  # a check that failed
INFEASIBLE = 3

CASES = [
    # ------------------------------------------------------------------ problem file: syntax and schema
    ("missing problem file", lambda t: ["run", str(t / "nope.toml")], R, "does not exist"),
    ("problem is a folder", lambda t: ["run", str(t)], R, "is a folder, not a regular file"),
    ("problem not UTF-8", lambda t: _run(t, text=b"\xff\xfe[problem]\n"), R, "not valid TOML"),
    ("TOML syntax error", lambda t: _run(t, text="[problem\nname = 1"), R, "not valid TOML"),
    ("unknown section", lambda t: _run(t, lambda d: d.update(controler={"x": 1})), R, r"unknown key.*controler"),
    ("unknown key in plant", lambda t: _run(t, _set("plant", "sample_time", 0.005)), R, r"unknown key.*sample_time"),
    ("missing plant", lambda t: _run(t, lambda d: d.pop("plant")), R, r"missing section \[plant\]"),
    ("missing ts", lambda t: _run(t, _set("plant", "ts", None)), R, "required key 'ts'"),
    ("negative ts", lambda t: _run(t, _set("plant", "ts", -0.005)), R,
     r"\[plant\]\.ts is out of range: allowed 0 < ts <= 1 s; got -0\.005"),
    ("ts as a string", lambda t: _run(t, _set("plant", "ts", "5 ms")), R, r"\[plant\]\.ts must be a finite number"),
    ("ts infinite", lambda t: _run(t, _set("plant", "ts", float("inf"))), R, "finite"),
    ("ts tiny: too many samples", lambda t: _run(t, _set("plant", "ts", 1e-9)), R, "samples; at most"),
    ("no outputs", lambda t: _run(t, _set("plant", "outputs", [])), R, "non-empty list"),
    ("repeated outputs", lambda t: _run(t, _set("plant", "outputs", ["body_velocity"] * 2)), R, "repeated"),
    ("unknown builder", lambda t: _run(t, _set("plant", "builder", "bicycle")), R, "unknown; available builders"),
    ("unknown output", lambda t: _run(t, _set("plant", "outputs", ["body_speed"])), R, "unknown outputs"),
    ("feed-through output", lambda t: _run(t, _set("plant", "outputs", ["body_velocity", "wheel_acceleration"])),
     R, "feed-through"),
    ("builder and matrices", lambda t: _run(t, _set("plant", "A", [[0]])), R, "exactly one of|needs all of A, B"),
    ("A without B, C", lambda t: _run(t, lambda d: (d["plant"].pop("builder"), d["plant"].update(A=[[0]]))), R,
     "needs all of A, B and C"),
    ("ragged A", lambda t: _run(t, lambda d: _matrix_plant(d, A=[[0, 0, 1, 0], [0, 0, 0]])), R, "rows must be equal"),
    ("unknown name in A", lambda t: _run(t, lambda d: _matrix_plant(d, B=[[0], [0], [0], ["c_w/m_x"]])), R,
     "unknown name 'm_x'"),
    ("code in an expression", lambda t: _run(t, lambda d: _matrix_plant(d, B=[[0], [0], [0], ["__import__('os')"]])),
     R, "not allowed"),
    ("3000-term expression", lambda t: _run(t, lambda d: _matrix_plant(d, B=[[0], [0], [0], [LONG_SUM]])),
     R, "nested too deeply|characters"),
    ("negative mass", lambda t: _run(t, lambda d: (d["parameters"]["system"].update(m_c=-300.0),
                                                  d["parameters"].pop("box"))), R, "needs it positive"),
    ("zero stiffness", lambda t: _run(t, lambda d: (d["parameters"]["model"].update(c_w=0.0),
                                                   d["parameters"].pop("box"))), R, "needs it positive"),
    ("unstable expression plant", lambda t: _run(t, lambda d: _matrix_plant(
        d, A=[[0, 0, 1, 0], [0, 0, 0, 1], ["-c_c/m_c", "c_c/m_c", "d_c/m_c", "d_c/m_c"],
              ["c_c/m_w", "-(c_c + c_w)/m_w", "d_c/m_w", "-d_c/m_w"]])), R, "growing mode"),
    ("system names differ", lambda t: _run(t, lambda d: d["parameters"]["system"].pop("d_c")), R,
     "same parameters"),
    ("box lo > hi", lambda t: _run(t, lambda d: d["parameters"]["box"].update(m_c=[300.0, 200.0])), R, "lo > hi"),
    ("box excludes model", lambda t: _run(t, lambda d: d["parameters"]["box"].update(m_c=[250.0, 300.0])), R,
     "contain the model value"),
    ("box excludes system", lambda t: _run(t, lambda d: d["parameters"]["box"].update(m_c=[200.0, 250.0])), R,
     "contain the system value"),
    ("box of no parameter", lambda t: _run(t, lambda d: d["parameters"]["box"].update(k_x=[1.0, 2.0])), R,
     "is not a parameter"),
    ("name escapes out/", lambda t: _run(t, _set("problem", "name", "../../x")), R, "identifier"),
    # ------------------------------------------------------------------ target section and files
    ("unknown target kind", lambda t: _run(t, _set("target", "kind", "measured")), R, "'iso8608' or 'file'"),
    ("road without speed", lambda t: _run(t, _set("target", "speed", None)), R, r"needs \['speed'\]"),
    ("speed infinite", lambda t: _run(t, _set("target", "speed", float("inf"))), R, "finite"),
    ("speed zero", lambda t: _run(t, _set("target", "speed", 0.0)), R,
     r"\[target\]\.speed is out of range: allowed 0 < speed"),
    ("length infinite", lambda t: _run(t, _set("target", "length", float("inf"))), R, "finite"),
    ("seed negative", lambda t: _run(t, _set("target", "seed", -1)), R, r"allowed 0 <= seed <= .*; got -1"),
    ("road class Z", lambda t: _run(t, _set("target", "road_class", "Z")), R, "not allowed"),
    ("taper nan", lambda t: _run(t, _set("target", "taper", float("nan"))), R, "finite"),
    ("target file missing", lambda t: _target(t, "") and ["run", str(PAPER), "--target", str(t / "none.csv"),
                                                          "--out", str(t / "out")], R, "does not exist"),
    ("target all zeros", lambda t: _target(t, HEAD + "".join(f"{k * 0.005:.6g},0,0\n" for k in range(200))), R,
     "do not vary"),
    ("target with NaN", lambda t: _target(t, HEAD + _rows(100) + "0.5,nan,1\n"), R, "NaN|nan"),
    ("ragged target row", lambda t: _target(t, HEAD + _rows(100) + "0.5,1\n"), R, "line"),
    ("duplicated column", lambda t: _target(t, "t,body_velocity,body_velocity,body_acceleration\n"
                                            + "".join(f"{k * 0.005:.6g},1,2,{k}\n" for k in range(200))), R,
     "more than once"),
    ("target not UTF-8", lambda t: _target(t, b"t,body_velocity,body_acceleration\n\xff\xfe,1,2\n"), R,
     "UTF-8|utf-8|decode"),
    ("target at a rate of no small ratio", lambda t: _target(t, HEAD + _rows(200, ts=0.005005)), R,
     r"sampled at 199\.8 Hz .*ratio 1\.001 is not a fraction up/down with up and down at most 1000"),
    ("target at another rate, not uniform", lambda t: _target(t, HEAD + "".join(
        ln for i, ln in enumerate(_rows(200, ts=0.01).splitlines(keepends=True)) if i != 100)), R,
     r"not uniform: 0\.02 s .*only a uniform file is resampled to ts"),
    ("target missing a column", lambda t: _target(t, "t,body_velocity,acc\n" + _rows(200)), R, "missing column"),
    ("target too short", lambda t: _target(t, HEAD + _rows(10)), R, "at least"),
    # ------------------------------------------------------------------ controller, feed-forward, verify
    ("unknown law", lambda t: _run(t, _set("controller", "kinds", ["smc", "pid"])), R, "unknown controller"),
    ("Phi >= 1", lambda t: _run(t, _set("controller", "Phi", [1.0])), R, "allowed 0 <= Phi < 1; got 1.0"),
    ("Phi per drive count", lambda t: _run(t, _set("controller", "Phi", [0.1, 0.2])), R, "one per input"),
    ("observer poles outside", lambda t: _run(t, _set("controller.observer", "poles", [1.5, 2.0])), R,
     "outside the unit disk"),
    ("observer L shape", lambda t: _run(t, lambda d: d["controller"].update(observer={"L": [[1.0, 2.0, 3.0]]})), R,
     "shape"),
    ("observer L unstable", lambda t: _run(t, lambda d: d["controller"].update(observer={"L": [[50.0], [900.0]]})),
     R, ">= 1"),
    ("surface radius 1.5", lambda t: _run(t, _set("controller.surface", "radius", 1.5)), R,
     r"\[controller\.surface\]\.radius is out of range: allowed 0 <= radius < 1; got 1\.5"),
    ("surface S unstable", lambda t: _run(t, lambda d: d["controller"].update(surface={"S": [[1.0, -0.2]]})), R,
     "outside the unit circle|does not respond"),
    ("leak zero", lambda t: _run(t, _set("controller", "estimator_leak", 0.0)), R, "0 < estimator_leak <= 1; got 0.0"),
    ("unknown feed-forward", lambda t: _run(t, _set("feedforward", "method", "magic")), R, "unknown feed-forward"),
    ("unknown limit key", lambda t: _run(t, lambda d: d["feedforward"].update(limits={"stroke": 0.1})), R,
     r"unknown key.*stroke"),
    ("weights count", lambda t: _run(t, _set("feedforward", "weights", [1.0])), R, "p = 2 outputs"),
    ("verify points", lambda t: _run(t, _set("verify", "points", ["corners"])), R, "choose from"),
    ("verify noise negative", lambda t: _run(t, _set("verify", "noise", [-1.0, 0.0])), R,
     r"\[verify\]\.noise\[0\] is out of range: allowed 0 <= noise"),
    ("baseline alpha 1.5", lambda t: _run(t, _set("baseline", "alpha", 1.5)), R, "<= 1"),
    # ------------------------------------------------------------------ structure the method cannot use
    ("rank(CB) < m", lambda t: _run(t, lambda d: _matrix_plant(d, B=[[0], [0], [0], [0]]), "--target",
                                    str(PROBLEMS / "quarter_car_road.csv")), R, r"rank\(CB\)"),
    ("surface disk unreachable", lambda t: _run(t, _set("plant", "outputs", ["body_displacement",
                                                                             "suspension_deflection"])),
     INFEASIBLE, "no sliding surface found.*Increase"),
    ("non-minimum phase", lambda t: ["run", str(_problem(t, text=SHAKER_WITH_SMC)), "--out", str(t / "out"),
                                     "--no-report", "--quiet"], R, "non-minimum phase"),
    ("stable inversion of a non-square model", lambda t: _run(t, _set("feedforward", "method", "stable_inversion")),
     INFEASIBLE, "square model"),
    # ------------------------------------------------------------------ output folder and options
    ("--out is a file", lambda t: (t / "f").write_text("x") and ["run", str(PAPER), "--out", str(t / "f")], R,
     "is a file"),
    ("unknown option", lambda t: ["run", str(PAPER), "--fast"], R, "unrecognized arguments"),
    ("no command", lambda t: [], R, "required"),
    # ------------------------------------------------------------------ identify
    ("record missing", lambda t: ["identify", str(t / "r.csv"), "--inputs", "x_0", "--outputs", "y", "--out",
                                  str(t / "out")], R, "does not exist"),
    ("input = output", lambda t: ["identify", str(_noise_record(t)), "--inputs", "x_0", "--outputs", "x_0",
                                  "--out", str(t / "out")], R, "both as input and as output"),
    ("constant input", lambda t: ["identify", str(_noise_record(t, const_input=True)), "--inputs", "x_0",
                                  "--outputs", "body_velocity", "--out", str(t / "out")], R, "constant"),
    ("unknown record column", lambda t: ["identify", str(_noise_record(t)), "--inputs", "x_0", "--outputs",
                                         "heave", "--out", str(t / "out")], R, "missing column"),
    ("blocking zero nan", lambda t: ["identify", str(_noise_record(t)), "--inputs", "x_0", "--outputs",
                                     "body_velocity", "--out", str(t / "out"), "--blocking-zero", "nan"], R,
     "not a finite number"),
    ("order zero", lambda t: ["identify", str(_noise_record(t)), "--inputs", "x_0", "--outputs", "body_velocity",
                              "--out", str(t / "out"), "--order", "0"], R,
     r"--order, --horizon and --blocking-zero are the keys of \[identification\]: \[identification\]\.order is out "
     r"of range: allowed 1 <= order <= 200; got 0"),
    ("order of 400 digits", lambda t: ["identify", str(_noise_record(t)), "--inputs", "x_0", "--outputs",
                                       "body_velocity", "--out", str(t / "out"), "--order", "9" * 400], R,
     r"allowed 1 <= order <= 200; got an integer of 400 digits"),
    ("horizon of 400 digits", lambda t: ["identify", str(_noise_record(t)), "--inputs", "x_0", "--outputs",
                                         "body_velocity", "--out", str(t / "out"), "--horizon", "9" * 400], R,
     r"allowed 2 <= horizon <= 10,000; got an integer of 400 digits"),
    ("sweep --workers of 400 digits", lambda t: ["sweep", str(PAPER), "--workers", "9" * 400, "--out",
                                                 str(t / "out")], R,
     "--workers of 400 digits would start as many processes on this machine; at most 256"),
    # a record at another rate is resampled to --ts where the ratio is a small fraction (test_identify_pipeline)
    ("record at a rate of no small ratio to --ts", lambda t: ["identify", str(_noise_record(t)), "--inputs", "x_0",
                                                              "--outputs", "body_velocity", "--out", str(t / "out"),
                                                              "--ts", "0.0073331"], R,
     "is not a fraction up/down"),
    ("horizon too long", lambda t: ["identify", str(_noise_record(t, n=400)), "--inputs", "x_0", "--outputs",
                                    "body_velocity", "--out", str(t / "out"), "--horizon", "300"], R, "too few"),
    # ------------------------------------------------------------------ certify, export, sweep
    ("certify feed-forward only", lambda t: ["certify", str(PROBLEMS / "two_mass_shaker_nmp.toml"), "--out",
                                             str(t / "out")], R, "nothing to certify"),
    ("certify unknown law", lambda t: ["certify", str(PAPER), "--kinds", "pid"], R, "invalid choice"),
    ("export feed-forward only", lambda t: ["export", str(PROBLEMS / "two_mass_shaker_nmp.toml"), "--out",
                                            str(t / "out")], R, "no controller to export"),
    ("sweep with 0 workers", lambda t: ["sweep", str(PAPER), "--workers", "0", "--out", str(t / "out")], R,
     "at least one worker"),
    ("sweep targets of a file target", lambda t: ["sweep", str(PROBLEMS / "two_mass_shaker_nmp.toml"), "--seeds",
                                                  "1", "2", "--scheduler", "serial", "--out", str(t / "out")], R,
     "synthetic target"),
    # ------------------------------------------------------------------ sizes and special files (issue 18, item 4)
    ("target is a folder", lambda t: ["run", str(PAPER), "--target", str(t), "--out", str(t / "out")], R,
     r"CSV file '.*' is a folder, not a regular file"),
    ("target of 10 GB (10^7 rows and more)", lambda t: ["run", str(PAPER), "--target", str(_sparse(
        t, "big.csv", HEAD.encode(), 10**10)), "--out", str(t / "out")], R,
     r"has 9536\.7 MiB; at most 683\.6 MiB are read \(7,200,000 rows at most, the cap of synthetic targets\)"),
    ("RPC III target announcing 10^7 samples", lambda t: ["run", str(PAPER), "--target", str(_rpc(t, 10**7)),
                                                           "--out", str(t / "out")], R,
     "announces 10,000,000 samples per channel; at most 7,200,000 are read"),
    ("RPC III target of 10 GB", lambda t: ["run", str(PAPER), "--target", str(_rpc(t, size=10**10)), "--out",
                                           str(t / "out")], R, r"has 10,000,000,000 bytes, more than 7,200,000 sample"),
    ("problem file of 100 MB", lambda t: ["run", str(_sparse(t, "p.toml", PAPER.read_bytes(), 10**8)), "--out",
                                          str(t / "out")], R, r"problem file .* has 95\.4 MiB; at most 32\.0 MiB"),
    ("certificate of 1 GB", lambda t: ["check", str(_sparse(t, "c.json", b"{", 10**9))], R,
     r"certificate file .* has 953\.7 MiB; at most 256\.0 MiB"),
    ("record is a folder", lambda t: ["identify", str(t), "--inputs", "x_0", "--outputs", "y", "--out",
                                      str(t / "out")], R, "is a folder, not a regular file"),
    ("check a character device", lambda t: ["check", "/dev/null"], R,
     r"certificate file '/dev/null' is a character device, not a regular file"),
    # ------------------------------------------------------------------ numbers no float holds (item 5)
    ("400-digit parameter", lambda t: _run(t, lambda d: d["parameters"]["model"].update(m_c=_digits(400))), R,
     r"\[parameters\.model\]\.m_c must be a finite number of plausible magnitude .*an integer of 400 digits"),
    ("400-digit integer in an expression", lambda t: _run(t, lambda d: _matrix_plant(
        d, B=[[0], [0], [0], ["9" * 400 + " * c_w/m_w"]])), R, r"is beyond the float range \(\|x\| < 1\.8e308\)"),
    ("400-digit ts", lambda t: _run(t, _set("plant", "ts", _digits(400))), R,
     r"\[plant\]\.ts must be a finite number of plausible magnitude .*an integer of 400 digits"),
    ("5000-digit integer in a problem file", lambda t: _run(t, text=PAPER.read_text().replace(
        "ts = 0.005", "ts = " + "9" * 5000)), R, r"p\.toml: a number has too many digits"),
    ("5000-digit integer in a certificate", lambda t: ["check", str(_csv(t, VALID_CERT.read_text().replace(
        '"ts": 0.005', '"ts": ' + "9" * 5000), "c.json"))], R, "a number has too many digits"),
    ("400-digit seed", lambda t: _run(t, _set("target", "seed", _digits(400))), R,
     r"\[target\]\.seed is out of range: allowed 0 <= seed <= 9,223,372,036,854,775,807; got an integer of 400"),
    ("verify samples 1e9", lambda t: _run(t, _set("verify", "samples", 10**9)), R,
     r"\[verify\]\.samples is out of range: allowed 0 <= samples <= 20,000; got 1,000,000,000"),
    ("verify samples as 1e9 (a float)", lambda t: _run(t, _set("verify", "samples", 1e9)), R,
     r"\[verify\]\.samples must be an integer, got 1e\+09"),
    ("verify grid of 1000", lambda t: _run(t, lambda d: d.setdefault("verify", {}).update(grid=1000, points=["grid"])),
     R, r"give 1,000,000,000,000,002 points of the box .*at most 20,000 are simulated"),
    ("verify memory", lambda t: _run(t, _set("verify", "samples", 15000)), R,
     r"15,034 points of the box x 4,000 samples need about 5\.4 GiB of work arrays; at most 4 GiB"),
    ("sweep --length 1e9", lambda t: _sweep(t, "--length", "1e9"), R,
     r"\[target\] length = 1e\+09 s at ts = 0\.005 s is 2e\+11 samples; at most 7,200,000"),
    ("sweep --seeds -1", lambda t: _sweep(t, "--seeds", "-1"), R, r"\[target\]\.seed is out of range.*got -1"),
    ("sweep --samples 1e9", lambda t: _sweep(t, "--points", "random", "--samples", str(10**9)), R,
     r"\[verify\]\.samples is out of range: allowed 0 <= samples <= 20,000; got 1,000,000,000"),
    ("sweep --grid 1000", lambda t: _sweep(t, "--points", "grid", "--grid", "1000"), R, "points of the box"),
    ("sweep --samples 1e9 (not an integer)", lambda t: _sweep(t, "--samples", "1e9"), R,
     r"^studio sweep: error: argument --samples: invalid int value: '1e9' \(see studio sweep --help\)\n$"),
    # ------------------------------------------------------------------ physical plausibility (item 6)
    ("sweep --radius -0.2", lambda t: _sweep(t, "--radius", "-0.2"), R,
     r"\[controller\.surface\]\.radius is out of range: allowed 0 <= radius < 1; got -0\.2"),
    ("sweep --phi 1.5", lambda t: _sweep(t, "--phi", "1.5"), R,
     r"\[controller\]\.Phi\[0\] is out of range: allowed 0 <= Phi < 1; got 1\.5"),
    ("sweep --radius nan", lambda t: _sweep(t, "--radius", "nan"), R, "a finite number; got nan"),
    ("sweep --speeds 1e400", lambda t: _sweep(t, "--speeds", "1e400"), R,
     r"\[target\]\.speed is out of range: allowed 0 < speed <= 150 m/s, a finite number; got inf"),
    ("sweep --road-classes Z", lambda t: _sweep(t, "--road-classes", "Z"), R,
     r"\[target\]\.road_class = 'Z' is not allowed; choose from"),
    ("verify noise 1e300", lambda t: _run(t, _set("verify", "noise", [1e300, 1e300])), R,
     r"\[verify\]\.noise\[0\] is out of range: allowed 0 <= noise <= 1e\+06; got 1e\+300"),
    ("feed-forward reg 1e300", lambda t: _run(t, _set("feedforward", "reg", 1e300)), R,
     r"\[feedforward\]\.reg is out of range: allowed 0 <= reg <= 1\.0; got 1e\+300"),
    ("ts of 2 s", lambda t: _run(t, _set("plant", "ts", 2.0)), R, r"allowed 0 < ts <= 1 s; got 2\.0"),
    ("speed 1000 m/s", lambda t: _run(t, _set("target", "speed", 1000.0)), R, r"0 < speed <= 150 m/s; got 1000\.0"),
    ("parameter 1e20", lambda t: _run(t, lambda d: (d["parameters"]["model"].update(c_w=1e20),
                                                   d["parameters"].pop("box"))), R,
     r"\[parameters\.model\]\.c_w is out of range: allowed -1e\+12 <= c_w <= 1e\+12; got 1e\+20"),
    ("identification order 10^6", lambda t: _run(t, lambda d: d.update(identification={"order": 10**6})), R,
     r"\[identification\]\.order is out of range: allowed 1 <= order <= 200; got 1,000,000"),
    ("baseline iterations 10^9", lambda t: _run(t, _set("baseline", "iterations", 10**9)), R,
     r"\[baseline\]\.iterations is out of range: allowed 0 <= iterations <= 10,000; got 1,000,000,000"),
    # ------------------------------------------------------------------ check
    ("check a folder", lambda t: ["check", str(t)], R, "folder|directory|not a certificate"),
    ("check a binary file", lambda t: ["check", str(_csv(t, bytes(range(256)) * 4, "c.json"))], R,
     "not valid JSON|not a certificate|UTF-8"),
    ("check a missing file", lambda t: ["check", str(t / "c.json")], R, "does not exist"),
    ("certificate with NaN", lambda t: ["check", str(_csv(t, VALID_CERT.read_text().replace(
        '"ts": 0.005', '"ts": NaN'), "c.json"))], R, "NaN|finite|not valid"),
    ("certificate with a string", lambda t: ["check", str(_cert_file(t, "issue", lambda d: d.update(ts="fast")))],
     R, "ts"),
    ("forged rate", lambda t: ["check", str(_cert_file(t, "issue", lambda d: d["controllers"]["smc"].update(
        rate=0.5)))], F, "rate"),
    ("emptied certificate", lambda t: ["check", str(_cert_file(t, "issue", lambda d: d.update(controllers={})))], F,
     "no controller"),
    ("certificate of a missing problem", lambda t: ["check", str(_cert_file(t, "issue", lambda d: d.update(
        problem_file=str(t / "gone.toml"))))], F, "does not exist|missing|not found"),
]


@pytest.mark.parametrize("case, argv, code, pattern", CASES, ids=[c[0] for c in CASES])
def test_bad_input(tmp_path, capsys, case, argv, code, pattern):
    args = argv(tmp_path)
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse: usage errors exit 2 with a message
        rc = exc.code
    captured = capsys.readouterr()
    text = captured.err + captured.out
    assert rc == code, f"{case}: exit {rc}, expected {code}\n{text}"
    assert "Traceback" not in text
    assert re.search(pattern, text, flags=re.I), f"{case}: message does not match {pattern!r}:\n{text}"
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".out") or p.name == "out"]
    assert not leftovers, f"{case}: output left behind: {leftovers}"


def test_table_covers_every_command(tmp_path):
    assert len(CASES) >= 60
    commands = {}
    for i, (_, argv, code, _) in enumerate(CASES):
        sub = tmp_path / str(i)
        sub.mkdir()
        args = argv(sub)
        commands.setdefault(args[0] if args else "(none)", set()).add(code)
    assert {"run", "identify", "certify", "check", "export", "sweep"} <= set(commands)
    assert {R, F, INFEASIBLE} <= set().union(*commands.values())


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_fails_before_the_work(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    rc = main(["run", str(PAPER), "--out", str(ro / "x"), "--quiet"])
    assert rc == 2 and "not writable" in capsys.readouterr().err
