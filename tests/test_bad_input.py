"""Bad input gets a clear error of the StudioError family, never a wrong answer or a deep traceback."""

import tomllib

import numpy as np
import pytest
from conftest import PROBLEMS

from studio.cli import main
from studio.discretize import DiscretePlant
from studio.errors import (
    DimensionError,
    ExpressionError,
    ProblemError,
    StructureError,
    StudioError,
    TargetError,
)
from studio.io.csv import read_csv
from studio.plant import parse_expression, plant_from_matrices
from studio.problem import parse_problem
from studio.signals import MIN_SAMPLES, check_target
from studio.structure import canonical_form

BASE = tomllib.loads((PROBLEMS / "quarter_car_paper.toml").read_text())


def _edit(**changes):
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in BASE.items()}
    data["parameters"] = {k: dict(v) for k, v in BASE["parameters"].items()}
    for path, value in changes.items():
        sec, _, key = path.partition("__")
        if key:
            if value is None:
                data[sec].pop(key, None)
            else:
                data[sec][key] = value
        else:
            data[sec] = value
    return data


def _csv(tmp_path, text):
    p = tmp_path / "t.csv"
    p.write_text(text)
    return p


def _good_rows(n=100, ts=0.005, t0=0.0):
    return "".join(f"{t0 + k * ts:.6g},{np.sin(k / 7):.6f},{np.cos(k / 5):.6f}\n" for k in range(n))


_HEAD = "t,body_velocity,body_acceleration\n"


def _read(path):
    """A measured target as the pipeline reads it (studio.pipeline.make_target)."""
    return read_csv(path, ("body_velocity", "body_acceleration"), ts=0.005, min_rows=MIN_SAMPLES)


CASES = [
    # (id, callable, exception, message pattern)
    ("unknown top-level section", lambda tmp: parse_problem(_edit(controler={"x": 1})), ProblemError,
     r"unknown key\(s\) \['controler'\].*allowed keys"),
    ("unknown key in [plant]", lambda tmp: parse_problem(_edit(plant__sample_time=0.005)), ProblemError,
     r"unknown key\(s\) \['sample_time'\] in \[plant\]; allowed keys: \[.*'ts'"),
    ("missing ts", lambda tmp: parse_problem(_edit(plant__ts=None)), ProblemError, r"missing the required key 'ts'"),
    ("negative ts", lambda tmp: parse_problem(_edit(plant__ts=-1.0)), ProblemError, "allowed 0 < ts <= 1 s; got -1.0"),
    ("ts as string", lambda tmp: parse_problem(_edit(plant__ts="5 ms")), ProblemError, r"\[plant\]\.ts must be"),
    ("box without model value", lambda tmp: parse_problem(_edit(parameters__box={"m_c": [250.0, 300.0]})),
     ProblemError, "must contain the model value"),
    ("phi out of range", lambda tmp: parse_problem(_edit(controller__Phi=[1.2])), ProblemError,
     r"\[controller\]\.Phi\[0\] is out of range: allowed 0 <= Phi < 1; got 1.2"),
    ("surface with both radius and S",
     lambda tmp: parse_problem(_edit(controller__surface={"radius": 0.3, "S": [[1.0, 0.0]]})), ProblemError,
     "exactly one of"),
    ("unknown controller", lambda tmp: parse_problem(_edit(controller__kinds=["pid"])), ProblemError, "pid"),
    ("plant with two sources",
     lambda tmp: parse_problem(_edit(plant__A=[[0]], plant__B=[[0]], plant__C=[[0]])), ProblemError,
     "exactly one of"),
    ("wrong shape: B rows",
     lambda tmp: DiscretePlant(A=np.eye(3), B=np.ones((2, 1)), C=np.ones((1, 3)), D=None, Ts=0.1), DimensionError,
     r"B has shape \(2, 1\), expected \(3, any\)"),
    ("wrong shape: C columns in expressions",
     lambda tmp: plant_from_matrices(name="x", param_names=["k"], A=[[0, 1], ["-k", 0]], B=[[0], [1]],
                                     C=[[1, 0, 0]], output_names=["y"]), DimensionError, r"plant\.C has shape"),
    ("unknown name in expression", lambda tmp: parse_expression("-c_c/m_x", {}, where="plant.A[2][0]"),
     ExpressionError, r"unknown name 'c_c'"),
    ("no eval: attribute access", lambda tmp: parse_expression("__import__('os').getcwd()", {}), ExpressionError,
     "not allowed"),
    ("rank(CB) < m", lambda tmp: canonical_form(np.diag([0.5, 0.6]) + np.diag([1.0], 1), np.array([[0.0], [1.0]]),
                                                  np.array([[1.0, 0.0]])), StructureError, r"rank\(CB\) = 0 < m = 1"),
    ("NaN in target array", lambda tmp: check_target(np.array([[0.0, np.nan]] * 100), names=("a", "b")), TargetError,
     "NaN"),
    ("NaN in target CSV",
     lambda tmp: _read(_csv(tmp, _HEAD + _good_rows(50) + "0.25,nan,1.0\n" + _good_rows(50, t0=0.255))),
     TargetError, r"NaN/inf .* line 52 \(data row 51\), column 'body_velocity'"),
    ("wrong Ts in CSV", lambda tmp: _read(_csv(tmp, _HEAD + _good_rows(100, 0.01))),
     TargetError, r"sampling time 0\.01 s at line 3 differs from ts = 0\.005"),
    ("missing column in CSV", lambda tmp: _read(_csv(tmp, "t,body_velocity,acc\n" + _good_rows(100))),
     TargetError, r"missing column\(s\) \['body_acceleration'\]; the file has \['body_velocity', 'acc'\]"),
    ("too-short CSV", lambda tmp: _read(_csv(tmp, _HEAD + _good_rows(10))), TargetError, "at least 64"),
    ("first column not the time", lambda tmp: _read(_csv(tmp, "body_velocity,t,body_acceleration\n" + _good_rows(100))),
     TargetError, "the first column must be the time"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_table(tmp_path, case):
    _, fn, exc, pattern = case
    with pytest.raises(exc, match=pattern) as info:
        fn(tmp_path)
    assert isinstance(info.value, StudioError)


def test_cli_reports_unknown_key_without_traceback(tmp_path, capsys):
    text = (PROBLEMS / "quarter_car_paper.toml").read_text().replace("[target]", "[target]\nroad = 'bumpy'")
    p = tmp_path / "bad.toml"
    p.write_text(text)
    code = main(["run", str(p), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert "unknown key(s) ['road'] in [target]" in err and "Traceback" not in err


def test_cli_wrong_ts_target(tmp_path, capsys):
    """A target at another rate is resampled where the ratio is a small fraction (tests/test_io_csv.py); at a step
    of 1.234 ms (ratio 0.2468 = 617/2500) it is none, so the target is refused before any work."""
    p = _csv(tmp_path, "t,body_velocity,body_acceleration\n" + _good_rows(200, 0.001234))
    code = main(["run", str(PROBLEMS / "quarter_car_paper.toml"), "--target", str(p), "--out", str(tmp_path / "o")])
    assert code == 2
    assert "is not a fraction up/down" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_csv_row_cap_is_the_synthetic_target_cap(tmp_path, monkeypatch):
    """A measured target is capped at the synthetic targets' MAX_SAMPLES: by its line count before any parsing,
    and by its data rows after (comments and blank lines do not count). The cap made small, not the file large."""
    import studio.io.csv as csv_mod
    from studio.problem import MAX_SAMPLES

    assert csv_mod.MAX_SAMPLES is MAX_SAMPLES
    monkeypatch.setattr(csv_mod, "MAX_SAMPLES", 100)
    path = _csv(tmp_path, _HEAD + "# a comment\n" * 50 + _good_rows(100))
    assert _read(path)[1].shape == (100, 2)  # exactly the cap: read
    path = _csv(tmp_path, _HEAD + _good_rows(101))
    with pytest.raises(TargetError, match=r"t\.csv: 101 data rows; at most 100 samples are read, the cap of synthetic"):
        _read(path)
    monkeypatch.setattr(csv_mod, "EXTRA_LINES", 0)
    with pytest.raises(TargetError, match=r"t\.csv has 102 lines; at most 100 rows \(samples\) are read"):
        _read(path)


def test_rpc3_cap_is_the_synthetic_target_cap(tmp_path, monkeypatch):
    import studio.io.rpc3 as rpc_mod
    from studio.problem import MAX_SAMPLES

    assert rpc_mod.MAX_SAMPLES is MAX_SAMPLES
    path = rpc_mod.write_rpc3(tmp_path / "t.rsp", np.ones((300, 2)), names=["a", "b"], units=["m", "m"], ts=0.005)
    assert rpc_mod.read_rpc3(path)[1].shape == (300, 2)
    monkeypatch.setattr(rpc_mod, "MAX_SAMPLES", 299)
    with pytest.raises(TargetError, match="announces 300 samples per channel; at most 299 are read"):
        rpc_mod.read_rpc3(path)


def test_every_reader_refuses_special_files(tmp_path):
    """Problem files, targets and records, RPC III files, certificates and model files: one guarded open."""
    from studio.certificate import load
    from studio.errors import CertificateError
    from studio.io.identification import load_model
    from studio.io.rpc3 import read_rpc3
    from studio.problem import load_problem

    readers = [(load_problem, ProblemError, "problem file"), (_read, TargetError, "CSV file"),
               (read_rpc3, TargetError, "RPC III file"), (load, CertificateError, "certificate file"),
               (load_model, TargetError, "model file")]
    for reader, exc, what in readers:
        folder = (f"{tmp_path} is a directory, not a certificate file; give the certificate.json in it"
                  if reader is load else f"{what} '{tmp_path}' is a folder, not a regular file")
        with pytest.raises(exc, match=folder):
            reader(tmp_path)
        with pytest.raises(exc, match=f"{what} '/dev/zero' is a character device, not a regular file"):
            reader("/dev/zero")
        with pytest.raises(exc, match=f"{what} '{tmp_path / 'none'}' does not exist"):
            reader(tmp_path / "none")
    big = tmp_path / "model.npz"
    with big.open("wb") as fh:
        fh.truncate(10**9)  # sparse: no disk space
    with pytest.raises(TargetError, match=r"model file .* has 953\.7 MiB; at most 64\.0 MiB are read"):
        load_model(big)
