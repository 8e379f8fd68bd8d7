"""The one CSV reader and writer (studio.io.csv): what it accepts, what it returns (checked against the
standard library's csv module), and one clear error per kind of bad file."""

from __future__ import annotations

import csv as stdlib_csv
import re

import numpy as np
import pytest
from conftest import PROBLEMS

from studio.errors import DimensionError, StudioError, TargetError
from studio.io.csv import read_csv, read_csv_signals, write_csv

TS = 0.005


def _rows(n, ts=TS, t0=0.0, cols=2):
    return "".join(f"{t0 + k * ts:.6g}," + ",".join(f"{np.sin(k / (5 + c)):.9f}" for c in range(cols)) + "\n"
                   for k in range(n))


def _file(tmp_path, text, name="f.csv"):
    p = tmp_path / name
    p.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    return p


def test_committed_record_against_the_csv_module():
    """Every value equals float() of the stdlib csv module's field; columns come in the requested order."""
    path = PROBLEMS / "quarter_car_record.csv"
    with path.open(newline="") as fh:
        rows = list(stdlib_csv.reader(fh))
    header, body = rows[0], rows[1:]
    want = ["body_acceleration", "x_0"]
    t, X, ts = read_csv(path, want, ts=TS, min_rows=200)
    np.testing.assert_array_equal(t, [float(r[0]) for r in body])
    for j, name in enumerate(want):
        np.testing.assert_array_equal(X[:, j], [float(r[header.index(name)]) for r in body])
    assert ts == TS and X.shape == (len(body), 2)
    _, _, ts_mean = read_csv(path, want)  # without ts: the mean step, which matches 0.005 to rounding
    assert ts_mean == pytest.approx(TS, rel=1e-12)


def test_write_then_read_is_bit_exact(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(300) * 0.001
    X = rng.standard_normal((300, 3)) * np.array([1e-9, 1.0, 1e7])
    p = write_csv(tmp_path / "w.csv", t, X, columns=["a", "b", "c"], comments=["from the test", "second line"])
    assert p.read_text().startswith("# from the test\n# second line\nt,a,b,c\n")
    t2, X2, ts = read_csv(p, ["c", "a", "b"], ts=0.001)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_array_equal(X2, X[:, [2, 0, 1]])


def test_comments_blank_lines_crlf_bom_and_spaces(tmp_path):
    """What spreadsheets and hand edits produce: all accepted, same numbers as the clean file."""
    clean = "t,a,b\n" + _rows(80)
    _, ref, _ = read_csv(_file(tmp_path, clean, "clean.csv"), ["a", "b"], ts=TS)
    lines = clean.splitlines()
    messy = ("\ufeff# exported by a rig\n\n" + lines[0] + "  # header comment\n" + "\n".join(lines[1:40])
             + "\n   \n,,\n# a comment between rows\n"
             + "\n".join(" " + ln.replace(",", " , ") for ln in lines[40:]) + "\n\n")
    for name, text in (("messy.csv", messy), ("crlf.csv", messy.replace("\n", "\r\n"))):
        t, X, ts = read_csv(_file(tmp_path, text, name), ["a", "b"], ts=TS)
        np.testing.assert_array_equal(X, ref)
        assert t.size == 80 and ts == TS


def test_nan_in_a_column_not_read_is_accepted(tmp_path):
    text = "t,a,unused\n" + "".join(f"{k * TS:.6g},{k},{'nan' if k == 3 else k}\n" for k in range(10))
    _, X, _ = read_csv(_file(tmp_path, text), ["a"], ts=TS)
    np.testing.assert_array_equal(X[:, 0], np.arange(10))


BAD = [
    ("missing file", None, dict(), "does not exist"),
    ("empty file", "", dict(), r"is empty .*expected a header 't,a,b'"),
    ("only comments", "# nothing here\n\n  \n", dict(), "is empty"),
    ("not UTF-8", b"t,a,b\n0,1,2\n0.005,\xe9,3\n", dict(), r"line 3 is not UTF-8 text \(byte 0xe9"),
    ("first column not t", "Zeit,a,b\n" + _rows(10), dict(), r"first column must be the time .*found 'Zeit'"),
    ("missing column", "t,a,c\n" + _rows(10), dict(), r"missing column\(s\) \['b'\]; the file has \['a', 'c'\]"),
    ("duplicated column", "t,a,b,a\n" + _rows(10, cols=3), dict(), r"names column\(s\) \['a'\] more than once"),
    ("empty column name", "t,a,b,\n" + _rows(10, cols=3), dict(), "empty column name at position 4"),
    ("ragged row", "# c\nt,a,b\n" + _rows(5) + "0.025,1.0\n" + _rows(5, t0=0.03), dict(),
     r"line 8 has 2 fields, the header has 3"),
    ("ragged everywhere", "t,a,b\n" + _rows(10, cols=3), dict(), r"line 2 has 4 fields, the header has 3"),
    ("non-numeric", "t,a,b\n\n" + _rows(4) + "0.02,1.0,abc\n" + _rows(5, t0=0.025), dict(),
     r"line 7, column 'b': 'abc' is not a number"),
    ("empty field", "t,a,b\n" + _rows(4) + "0.02,,1.0\n" + _rows(5, t0=0.025), dict(),
     r"line 6, column 'a': an empty field is not a number"),
    ("NaN", "t,a,b\n" + _rows(6) + "0.03,nan,1\n" + _rows(5, t0=0.035), dict(),
     r"1 NaN/inf value\(s\) .*line 8 \(data row 7\), column 'a'"),
    ("inf in t", "t,a,b\n" + _rows(3) + "inf,1,1\n" + _rows(5, t0=0.02), dict(),
     r"line 5 \(data row 4\), column 't'"),
    ("non-uniform", "t,a,b\n" + _rows(5) + _rows(5, t0=0.03), dict(), r"not uniform: 0\.01 s to line 7"),
    ("wrong ts", "t,a,b\n" + _rows(20, ts=0.01), dict(ts=TS), r"sampling time 0\.01 s at line 3 differs from ts = "),
    ("decreasing time", "t,a,b\n" + _rows(10, ts=-TS), dict(), "does not increase"),
    ("too few rows", "t,a,b\n" + _rows(10), dict(min_rows=64), r"10 data rows after the header, expected at least 64"),
    ("one row", "t,a,b\n" + _rows(1), dict(), r"1 data rows after the header, expected at least 2"),
    ("bad ts", "t,a,b\n" + _rows(10), dict(ts=-1.0), "positive sampling time"),
]


@pytest.mark.parametrize("text, kw, match", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_file_gives_a_clear_error(tmp_path, text, kw, match):
    path = tmp_path / "missing.csv" if text is None else _file(tmp_path, text)
    with pytest.raises(TargetError, match=match) as info:
        read_csv(path, ["a", "b"], **kw)
    assert isinstance(info.value, StudioError)


def test_writer_rejects_what_the_reader_would(tmp_path):
    t = np.arange(5.0)
    with pytest.raises(DimensionError, match="values has shape"):
        write_csv(tmp_path / "x.csv", t, np.zeros((5, 2)), columns=["a"])
    with pytest.raises(DimensionError, match="t has shape"):
        write_csv(tmp_path / "x.csv", np.zeros((5, 1)), np.zeros((5, 1)), columns=["a"])
    for bad in (["t"], ["a,b"], ["a", "a"], [" a"], ["a#"]):
        with pytest.raises(TargetError, match="cannot be written"):
            write_csv(tmp_path / "x.csv", t, np.zeros((5, 1)) if len(bad) == 1 else np.zeros((5, 2)), columns=bad)
    with pytest.raises(TargetError, match="NaN"):
        write_csv(tmp_path / "x.csv", t, np.full((5, 1), np.nan), columns=["a"])
    with pytest.raises(TargetError, match="line break"):
        write_csv(tmp_path / "x.csv", t, np.zeros((5, 1)), columns=["a"], comments=["two\nlines"])


# ------------------------------------------------------------------ files as lab software exports them

def _table(n=80, ts=TS):
    t = np.arange(n) * ts
    return t, np.column_stack([np.sin(t * 7.0), 1e-3 * np.cos(t * 3.0) - 2e-4])


def _lab(t, X, *, header, sep=",", decimal=".", t_scale=1.0, extra=None):
    rows = []
    for k in range(t.size):
        fields = [repr(float(t[k] * t_scale)), *(repr(float(v)) for v in X[k]), *(extra or [])]
        rows.append(sep.join(f.replace(".", decimal) for f in fields))
    return header + "\n" + "\n".join(rows) + "\n"


LAB_FORMS = [
    ("t [s]", dict(header="t [s],a,b")),
    ("time", dict(header="time,a,b")),
    ("Time (s)", dict(header="Time (s),a,b")),
    ("t in ms", dict(header="t [ms],a,b", t_scale=1e3)),
    ("quoted header", dict(header='"time [s]","a","b"')),
    ("quoted names with units", dict(header='"t [s]";"a [m/s]";"b [m/s^2]"', sep=";", decimal=",")),
    ("semicolon, decimal comma", dict(header="t;a;b", sep=";", decimal=",")),
    ("semicolon, decimal point", dict(header="t;a;b", sep=";")),
    ("tab, decimal comma", dict(header="Time [s]\ta\tb", sep="\t", decimal=",")),
    ("tab, decimal point", dict(header="t\ta\tb", sep="\t")),
]


@pytest.mark.parametrize("kw", [c[1] for c in LAB_FORMS], ids=[c[0] for c in LAB_FORMS])
def test_lab_forms_read_the_same_numbers(tmp_path, kw):
    """Each form gives the numbers of the plain file, bit for bit (a decimal comma is the same text)."""
    t, X = _table()
    ref = read_csv_signals(_file(tmp_path, _lab(t, X, header="t,a,b"), "plain.csv"), ["a", "b"], ts=TS)
    got = read_csv_signals(_file(tmp_path, _lab(t, X, **kw)), ["a", "b"], ts=TS, units=["m/s", "m/s^2"])
    np.testing.assert_array_equal(got.values, ref.values)
    np.testing.assert_allclose(got.t, ref.t, rtol=0, atol=1e-15)
    assert got.ts == TS and got.values.shape == (80, 2)
    assert not any("resampled" in n or "column '" in n for n in got.notes)
    assert ("decimal commas" in " ".join(got.notes)) == (kw.get("decimal") == ",")
    assert ("f.csv: time column in ms, converted to s" in got.notes) == ("t_scale" in kw)


# unit in the header, unit asked for, factor from the header's unit to the asked one (written out by hand)
CONVERSIONS = [
    ("mm/s", "m/s", 1e-3), ("g", "m/s^2", 9.80665), ("mm", "m", 1e-3), ("m/s²", "m/s^2", 1.0),
    ("mm/s^2", "m/s^2", 1e-3), ("deg", "rad", np.pi / 180), ("kN", "N", 1e3), ("m", "mm", 1e3),
    ("g", None, 9.80665), ("cm/s", "", 1e-2),
]


@pytest.mark.parametrize("unit, want, factor", CONVERSIONS, ids=[f"{c[0]}->{c[1]}" for c in CONVERSIONS])
def test_header_units_are_converted(tmp_path, unit, want, factor):
    t, X = _table()
    ref = read_csv_signals(_file(tmp_path, _lab(t, X, header="t,a,b"), "plain.csv"), ["a", "b"], ts=TS).values
    got = read_csv_signals(_file(tmp_path, _lab(t, X, header=f"t [s],a [{unit}],b")), ["a", "b"], ts=TS,
                           units=[want, "m"])
    np.testing.assert_allclose(got.values[:, 0], ref[:, 0] * factor, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(got.values[:, 1], ref[:, 1])  # no unit in the header: taken as asked
    assert got.units == ((want or {"g": "m/s^2", "cm/s": "m/s"}[unit]), "m")
    if factor != 1.0:
        assert any(f"column 'a' converted from {unit} to" in n for n in got.notes)
    assert read_csv(_file(tmp_path, _lab(t, X, header=f"t,a [{unit}],b"), "si.csv"), ["a"], ts=TS)[1][0, 0] \
        == pytest.approx(ref[0, 0] * (factor if want not in ("mm",) else 1.0))


LAB_BAD = [
    ("velocity for an acceleration", "t,a [m/s],b\n", dict(units=["m/s^2", None]),
     r"column 'a \[m/s\]': it is in m/s \(a velocity\), the signal is in m/s\^2 \(an acceleration\); "
     r"export it in m/s\^2 or one of mm/s\^2, cm/s\^2, g, mg, or name the right column"),
    ("unknown unit", "t,a [furlong],b\n", dict(units=["m", None]),
     r"unit 'furlong' is not known; it should be m \(a displacement\) or one of mm, cm, um, in;"),
    ("other unit, unknown kind", "t,a [V],b\n", dict(units=["mV", None]), r"unit 'V' differs from the signal's unit"),
    ("time in hours", "t [h],a,b\n", dict(), r"time column 't \[h\]': unit 'h' is not known"),
    ("Zeit", "Zeit [s];a;b\n", dict(), r"first column must be the time"),
]


@pytest.mark.parametrize("head, kw, match", [c[1:] for c in LAB_BAD], ids=[c[0] for c in LAB_BAD])
def test_lab_units_refused_clearly(tmp_path, head, kw, match):
    with pytest.raises(TargetError, match=match):
        read_csv_signals(_file(tmp_path, head + _rows(10)), ["a", "b"], ts=TS, **kw)


def test_ignored_columns_are_named(tmp_path):
    t, X = _table()
    text = "t [s];a;temperature [degC];b;note\n" + "".join(
        f"{float(t[k])!r};{float(X[k, 0])!r};21.5;{float(X[k, 1])!r};0\n".replace(".", ",") for k in range(t.size))
    got = read_csv_signals(_file(tmp_path, text), ["b", "a"], ts=TS)
    np.testing.assert_array_equal(got.values, X[:, [1, 0]])
    assert "f.csv: ignored column(s) temperature [degC], note; read b, a" in got.notes


def test_resampled_sine_equals_the_sine_sampled_at_ts(tmp_path):
    """A 1 kHz sine resampled to 200 Hz is the sine sampled at 200 Hz (away from the edges, where the
    polyphase filter sees the padding), and the note says what was done."""
    f, T = 3.0, 4.0
    t1 = np.arange(int(T * 1000)) / 1000.0
    X = np.column_stack([np.sin(2 * np.pi * f * t1), 0.5 * np.cos(2 * np.pi * 1.3 * f * t1 + 0.4)])
    got = read_csv_signals(_file(tmp_path, _lab(t1, X, header="t,a,b")), ["a", "b"], ts=TS, resample=True)
    t2 = np.arange(int(T * 200)) * TS
    want = np.column_stack([np.sin(2 * np.pi * f * t2), 0.5 * np.cos(2 * np.pi * 1.3 * f * t2 + 0.4)])
    assert got.values.shape == (800, 2) and got.ts == TS
    np.testing.assert_allclose(got.t, t2, rtol=0, atol=1e-12)
    inner = slice(40, -40)  # 0.2 s from either end
    err = np.max(np.abs(got.values[inner] - want[inner]))
    assert err < 2e-3, err
    assert "f.csv: resampled from 1000 Hz to 200 Hz (scipy.signal.resample_poly, up 1, down 5): 4000 -> 800 samples" \
        in got.notes
    # a second way: the decimation of the same samples by every fifth one (the sine is far below Nyquist)
    np.testing.assert_allclose(got.values[inner], X[::5][inner], atol=2e-3)
    # upsampling 100 Hz -> 200 Hz (up 2) too, and a ratio of 5/2 (500 Hz -> 200 Hz)
    for rate, up, down in ((100, 2, 1), (500, 2, 5)):
        tr = np.arange(int(T * rate)) / rate
        Xr = np.column_stack([np.sin(2 * np.pi * f * tr), np.zeros_like(tr)])
        g = read_csv_signals(_file(tmp_path, _lab(tr, Xr, header="t,a,b"), f"r{rate}.csv"), ["a", "b"], ts=TS,
                             resample=True)
        assert f"up {up}, down {down}" in " ".join(g.notes)
        np.testing.assert_allclose(g.values[inner, 0], want[inner, 0], atol=5e-3)


def test_resampling_refusals(tmp_path):
    t1 = np.arange(400) / 1000.0
    X = np.column_stack([np.sin(t1), np.cos(t1)])
    t_bad = t1.copy()
    t_bad[200:] += 0.0004  # one step of 1.4 ms
    with pytest.raises(TargetError, match=r"not uniform: 0\.0014 s .*only a uniform file is resampled to ts"):
        read_csv_signals(_file(tmp_path, _lab(t_bad, X, header="t,a,b")), ["a", "b"], ts=TS, resample=True)
    t_irr = np.arange(400) * (TS / np.sqrt(2))
    irr = r"sampled at 282\.843 Hz .* at 200 Hz .*ratio 0\.70710678 is not a fraction up/down .*at most 1000"
    with pytest.raises(TargetError, match=irr):
        read_csv_signals(_file(tmp_path, _lab(t_irr, X, header="t,a,b"), "irr.csv"), ["a", "b"], ts=TS,
                         resample=True)
    with pytest.raises(TargetError, match=r"sampling time 0\.001 s at line 3 differs from ts"):  # not asked to
        read_csv_signals(_file(tmp_path, _lab(t1, X, header="t,a,b"), "plain.csv"), ["a", "b"], ts=TS)


def test_drive_csv_has_units_and_reads_back(tmp_path):
    """drive.csv: header ``t [s],x_0 [m]``; the package's reader gives back the very drive."""
    from studio.io.drive import write_drive, write_predicted

    rng = np.random.default_rng(3)
    u = rng.standard_normal((300, 2)) * 1e-2
    write_drive(tmp_path, u, names=["x_0f", "x_0r"], units=["m", "m"], ts=TS)
    assert (tmp_path / "drive.csv").read_text().splitlines()[0] == "t [s],x_0f [m],x_0r [m]"
    t, back, ts = read_csv(tmp_path / "drive.csv", ["x_0f", "x_0r"], ts=TS)
    np.testing.assert_array_equal(back, u)
    np.testing.assert_array_equal(t, np.arange(300) * TS)
    s = read_csv_signals(tmp_path / "drive.csv", ["x_0r"], ts=TS, units=["mm"])  # converted on request
    np.testing.assert_allclose(s.values[:, 0], u[:, 1] * 1e3, rtol=1e-15)
    write_predicted(tmp_path, model=u, system=u, names=["body_velocity", "body_acceleration"], ts=TS,
                    units=["m/s", "m/s^2"])
    assert (tmp_path / "predicted_model.csv").read_text().startswith("t [s],body_velocity [m/s],body_acceleration "
                                                                     "[m/s^2]\n")
    np.testing.assert_array_equal(read_csv(tmp_path / "predicted_system.csv", ["body_acceleration"])[1][:, 0], u[:, 1])


PAPER = PROBLEMS / "quarter_car_paper.toml"
ROAD = PROBLEMS / "quarter_car_road.csv"


def _lab_road(tmp_path, *, seconds=4.0, header='"Time [s]";"body_velocity [mm/s]";"body_acceleration [g]";"T [degC]"'):
    """The committed 200 Hz road, first ``seconds`` s, as a lab exports it at 1 kHz: ';', decimal commas,
    quoted headers with units (mm/s, g) and a column the problem does not use."""
    from scipy.signal import resample_poly

    _, X, _ = read_csv(ROAD, ["body_velocity", "body_acceleration"], ts=TS)
    X = X[: int(seconds / TS)]
    Y = resample_poly(X, 5, 1, axis=0, padtype="line")
    t = np.arange(Y.shape[0]) / 1000.0
    rows = "".join(f"{t[k]:.3f};{Y[k, 0] * 1e3:.10g};{Y[k, 1] / 9.80665:.10g};21.5\n".replace(".", ",")
                   for k in range(t.size))
    return _file(tmp_path, header + "\n" + rows, "lab_road.csv"), X


def test_lab_target_at_1khz_end_to_end(tmp_path, capsys):
    """`studio run --target` on the 1 kHz lab export: exit 0, the notes on the console and in results.json,
    the target resampled back to the 200 Hz road it came from (rms to 0.1 %), drive.csv with units."""
    import json

    from studio.cli import main

    lab, X = _lab_road(tmp_path)
    out = tmp_path / "out"
    assert main(["run", str(PAPER), "--target", str(lab), "--out", str(out), "--no-report"]) == 0
    cap = capsys.readouterr()
    for said in ("lab_road.csv: resampled from 1000 Hz to 200 Hz (scipy.signal.resample_poly, up 1, down 5): "
                 "4000 -> 800 samples", "column 'body_velocity' converted from mm/s to m/s (x 0.001)",
                 "column 'body_acceleration' converted from g to m/s^2 (x 9.80665)",
                 "ignored column(s) T [degC]; read body_velocity, body_acceleration", "';'-separated, decimal commas"):
        assert f"  ... lab_road.csv: {said.split('lab_road.csv: ')[-1]}" in cap.err, cap.err
        assert said.split("lab_road.csv: ")[-1] in cap.out  # the VAF table's target line
    res = json.loads((out / "results.json").read_text())
    assert res["target"]["samples"] == 800 and len(res["target"]["notes"]) == 5
    np.testing.assert_allclose(res["target"]["rms"], np.sqrt(np.mean(X**2, axis=0)), rtol=1e-3)
    assert (out / "drive.csv").read_text().startswith("t [s],x_0 [m]\n")
    t, u, ts = read_csv(out / "drive.csv", ["x_0"], ts=TS)
    assert u.shape == (800, 1) and ts == TS


LAB_CLI_BAD = [
    ("velocity for an acceleration", '"t [s]";"body_velocity [mm/s]";"body_acceleration [mm/s]"',
     r"column 'body_acceleration \[mm/s\]': it is in mm/s \(a velocity\), the signal is in m/s\^2"),
    ("unknown unit", "t [s];body_velocity [knots];body_acceleration", r"unit 'knots' is not known"),
    ("non-uniform", None, r"the time steps are not uniform"),
    ("ratio not a fraction", "irr", r"is not a fraction up/down"),
]


@pytest.mark.parametrize("head, match", [c[1:] for c in LAB_CLI_BAD], ids=[c[0] for c in LAB_CLI_BAD])
def test_lab_target_refusals_exit_2_and_write_nothing(tmp_path, capsys, head, match):
    from studio.cli import main

    t = np.arange(1000) / 1000.0
    if head is None:
        t[500:] += 0.0003
    if head == "irr":
        t = np.arange(1000) * (TS / np.e)
    X = np.column_stack([np.sin(5 * t), np.cos(5 * t)])
    header = head if head not in (None, "irr") else "t;body_velocity;body_acceleration"
    bad = _file(tmp_path, _lab(t, X, header=header, sep=";", decimal=","), "bad.csv")
    out = tmp_path / "out"
    rc = main(["run", str(PAPER), "--target", str(bad), "--out", str(out), "--no-report", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert re.search(match, err), err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_record_units_checked_and_converted(tmp_path):
    """An identification record in lab form (';', decimal commas, x_0 in mm, velocity in mm/s) reads as the
    SI record; a velocity column given for an acceleration output is refused with exit 2."""
    from studio.cli import main
    from studio.io.identification import read_record

    rec = PROBLEMS / "quarter_car_record.csv"
    _, u, y, ts = read_record(rec, inputs=["x_0"], outputs=["body_velocity"], ts=TS)
    t = np.arange(u.shape[0]) * TS
    text = "t [s];x_0 [mm];body_velocity [mm/s]\n" + "".join(
        f"{float(t[k])!r};{float(u[k, 0] * 1e3)!r};{float(y[k, 0] * 1e3)!r}\n".replace(".", ",") for k in range(t.size))
    lab = _file(tmp_path, text, "lab_record.csv")
    _, u2, y2, _ = read_record(lab, inputs=["x_0"], outputs=["body_velocity"], ts=TS, units={"x_0": "m"})
    np.testing.assert_allclose(u2, u, rtol=1e-14)
    np.testing.assert_allclose(y2, y, rtol=1e-14)
    bad = _file(tmp_path, text.replace("body_velocity [mm/s]", "body_acceleration [mm/s]"), "bad_record.csv")
    out = tmp_path / "id"
    rc = main(["identify", str(bad), "--inputs", "x_0", "--outputs", "body_acceleration", "--ts", "0.005",
               "--out", str(out), "--quiet"])
    assert rc == 2 and not out.exists()


def test_rpc3_units_and_rate_through_the_entry_point(tmp_path):
    """The same conversions and resampling for an RPC III file (UNITS.CHAN_i, DELTA_T)."""
    from studio.io.rpc3 import write_rpc3
    from studio.io.signals import read_signal_file

    t = np.arange(2000) * 0.001
    X = np.column_stack([np.sin(2 * np.pi * 2 * t), np.cos(2 * np.pi * 1.5 * t)])
    rsp = write_rpc3(tmp_path / "r.rsp", X * [1e3, 1 / 9.80665], names=["v", "a"], units=["mm/s", "g"], ts=0.001)
    s = read_signal_file(rsp, ["v", "a"], ts=TS, units=["m/s", "m/s^2"], resample=True)
    t2 = np.arange(400) * TS
    want = np.column_stack([np.sin(2 * np.pi * 2 * t2), np.cos(2 * np.pi * 1.5 * t2)])
    np.testing.assert_allclose(s.values[40:-40], want[40:-40], atol=2e-3)  # float32 storage, filter edges cut
    assert s.units == ("m/s", "m/s^2") and s.ts == TS
    assert "r.rsp: resampled from 1000 Hz to 200 Hz (scipy.signal.resample_poly, up 1, down 5): 2000 -> 400 samples" \
        in s.notes and "r.rsp: channel 'a' converted from g to m/s^2 (x 9.80665)" in s.notes
    none = write_rpc3(tmp_path / "n.rsp", X, names=["v", "a"], units=["none", "-"], ts=TS)
    np.testing.assert_allclose(read_signal_file(none, ["v"], ts=TS, units=["m/s"]).values[:, 0], X[:, 0], rtol=1e-7)
    with pytest.raises(TargetError, match=r"channel 'a': it is in g \(an acceleration\), the signal is in m"):
        read_signal_file(rsp, ["a"], ts=0.001, units=["m"])
