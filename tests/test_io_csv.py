"""The one CSV reader and writer (studio.io.csv): what it accepts, what it returns (checked against the
standard library's csv module), and one clear error per kind of bad file."""

from __future__ import annotations

import csv as stdlib_csv

import numpy as np
import pytest
from conftest import PROBLEMS

from studio.errors import DimensionError, StudioError, TargetError
from studio.io.csv import read_csv, write_csv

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
