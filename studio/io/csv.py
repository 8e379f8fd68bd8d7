"""The one CSV reader of the package (measured targets, identification records) and its writer.

File format, for reading and writing alike::

    # comment lines (and anything after '#' on a line) are ignored, as are blank lines
    t,name_1,name_2,...          header: first column t (time in s), then one unique name per column
    0.000,1.5e-3,-2.0e-4,...     one row of numbers per sample, uniformly spaced in time

UTF-8 text (a leading byte-order mark is accepted), comma-separated, ``\\n`` or ``\\r\\n`` line ends.

:func:`read_csv` returns the named columns in the requested order and the sampling time, after checking
the header, the numbers (finite in the columns read), the number of rows and the time steps; every
error is a :class:`~studio.errors.TargetError` that names the file and, where there is one, the line
(1-based, as an editor shows it) and the column. :func:`write_csv` writes files it reads back bit for bit.

Why by hand around ``np.loadtxt``: ``loadtxt`` parses the numbers (C parser), but it knows no header,
its row counts skip comments and blank lines, and whitespace-only lines or a line of bare commas (what a
spreadsheet exports for an empty row) stop it. So the header is found and checked here, a file
``loadtxt`` rejects gets one retry with such lines emptied (line numbers kept), and a file it still
rejects is scanned line by line only to say where and why (ragged row, non-numeric value). On the
12,000-row problems/quarter_car_record.csv, measured side by side in one process (best of 40):
``np.loadtxt`` alone 2.9 ms, :func:`read_csv` with all its checks 4.0 ms, the two csv-module readers it
replaced 17.5 ms (targets) and 19.2 ms (records), with identical numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from studio.errors import DimensionError, TargetError
from studio.files import read_bytes
from studio.problem import MAX_SAMPLES

__all__ = ["read_csv", "write_csv"]


def _content(line: str) -> str:
    """The part of a line before any '#', without surrounding whitespace (and the '\\r' of CRLF files)."""
    return line.split("#", 1)[0].strip()


def _is_blank(line: str) -> bool:
    """Nothing but whitespace and commas before any '#': skipped like an empty line."""
    return not _content(line).strip(",").strip()


#: bytes allowed per field of a data row: the longest float text (``repr``, 24 characters), a comma, spaces
BYTES_PER_FIELD = 32
#: lines allowed besides the data rows (header, comments, blank lines)
EXTRA_LINES = 100_000


def _byte_cap(name: str):
    """The size cap of a CSV from its head: ``MAX_SAMPLES`` rows of as many fields as its header has."""

    def cap(head: bytes) -> int:
        first = next((ln for ln in head.split(b"\n") if ln.split(b"#", 1)[0].strip(b" \t\r,")), b"")
        fields = max(first.split(b"#", 1)[0].count(b",") + 1, 2)
        return EXTRA_LINES * 256 + (MAX_SAMPLES + 1) * fields * BYTES_PER_FIELD

    return cap


def _read_text(path: Path) -> str:
    raw = read_bytes(path, what="CSV file", error=TargetError, max_bytes=_byte_cap(path.name),
                     hint="check the path (relative paths in a problem file are relative to that file)",
                     why=f"{MAX_SAMPLES:,} rows at most, the cap of synthetic targets")
    lines = raw.count(b"\n")
    if lines > MAX_SAMPLES + EXTRA_LINES:
        raise TargetError(f"{path.name} has {lines:,} lines; at most {MAX_SAMPLES:,} rows (samples) are read, the cap "
                          f"of synthetic targets (10 h at 200 Hz); cut the record or resample it slower")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise TargetError(
            f"{path.name}: line {line} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
            f"expected a UTF-8 (or plain ASCII) CSV; save the file as UTF-8"
        ) from None
    return text[1:] if text.startswith("\ufeff") else text


def _header(lines: list[str], columns: list[str], name: str) -> tuple[int, list[str]]:
    """Index of the header line and its names; checks ``t`` first and unique, non-empty names."""
    h = next((i for i, ln in enumerate(lines) if not _is_blank(ln)), None)
    if h is None:
        raise TargetError(f"{name} is empty (no header, no rows); expected a header 't,{','.join(columns)}' "
                          f"and one row of numbers per sample")
    header = [c.strip() for c in _content(lines[h]).split(",")]
    if header[0] != "t":
        raise TargetError(f"{name}: the first column must be 't' (time in s), found {header[0]!r} in the header "
                          f"on line {h + 1}: {header}; name the time column t")
    if "" in header:
        raise TargetError(f"{name}: the header on line {h + 1} has an empty column name at position "
                          f"{header.index('') + 1}: {header}; name every column (or remove a trailing comma)")
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise TargetError(f"{name}: the header on line {h + 1} names column(s) {dup} more than once: {header}; "
                          f"column names must be unique")
    return h, header


def _data_lines(lines, h):
    """(line number, text) of every data line after the header, in file order."""
    return ((h + 2 + i, ln) for i, ln in enumerate(lines[h + 1 :]) if not _is_blank(ln))


def _line_of_row(lines, h, k) -> int:
    """File line number (1-based) of data row k (0-based)."""
    for i, (lineno, _) in enumerate(_data_lines(lines, h)):
        if i == k:
            return lineno
    return -1  # pragma: no cover - k is always a row that was parsed


def _loadtxt(body):
    try:
        return np.loadtxt(body, delimiter=",", comments="#", ndmin=2, dtype=float), None
    except ValueError as exc:
        return None, exc


def _parse(lines, h, header, name) -> np.ndarray:
    """The numbers after the header, (N, len(header))."""
    n = len(header)
    body = lines[h + 1 :]
    if not any(not _is_blank(ln) for ln in body):
        return np.zeros((0, n))
    data, exc = _loadtxt(body)
    if data is None:  # one retry with whitespace-only and comma-only lines emptied (line numbers kept)
        data, exc = _loadtxt(["" if _is_blank(ln) else ln for ln in body])
    if data is not None and data.shape[1] == n:
        return data
    for lineno, ln in _data_lines(lines, h):
        fields = _content(ln).split(",")
        if len(fields) != n:
            raise TargetError(f"{name}: line {lineno} has {len(fields)} fields, the header has {n} ({header}); "
                              f"every row needs one number per column")
        for col, f in zip(header, fields):
            try:
                float(f)
            except ValueError:
                what = "an empty field" if not f.strip() else f"{f.strip()!r}"
                raise TargetError(f"{name}: line {lineno}, column {col!r}: {what} is not a number; every entry "
                                  f"after the header must be a number") from None
    raise TargetError(f"{name}: cannot read the numbers after the header ({exc}); every entry after the header "
                      f"must be a decimal number")


def read_csv(path: str | Path, columns: Sequence[str], *, ts: float | None = None, rtol: float = 1e-6,
             min_rows: int = 2) -> tuple[np.ndarray, np.ndarray, float]:
    """Read named columns of a CSV file with a time column (the format in the module docstring).

    Parameters
    ----------
    path : path-like
    columns : sequence of str
        Names of the columns to return, in this order (each must be in the header).
    ts : float, optional
        Expected sampling time in s; default the mean step of the ``t`` column. Either way every step
        must equal it to ``rtol * ts + 1e-12`` s.
    rtol : float
        Relative tolerance of the sampling-time check (default 1e-6).
    min_rows : int
        Fewest data rows accepted (at least 2, which the sampling time needs).

    Returns
    -------
    t : ndarray, shape (N,)
        The time column in s.
    values : ndarray, shape (N, len(columns))
        The requested columns, in the order of ``columns``.
    ts : float
        The sampling time in s (``ts`` as given, or the mean step).

    Raises
    ------
    TargetError
        Missing or empty file; bytes that are not UTF-8; no ``t`` first in the header, an empty or
        duplicated column name; a requested column that is missing (the message lists the file's
        columns); a row with a different number of fields than the header or a non-numeric entry
        (which line); NaN/inf in ``t`` or a requested column (which line, which column); fewer than
        ``min_rows`` rows; non-uniform time steps or steps different from ``ts`` (which line).
    """
    path = Path(path)
    name = path.name
    if isinstance(columns, str):
        columns = [columns]
    columns = [str(c) for c in columns]
    if not columns:
        raise TargetError(f"name at least one column to read from {name}")
    if ts is not None:
        try:
            ts = float(ts)
        except (TypeError, ValueError):
            raise TargetError(f"ts must be a number of seconds, got {ts!r}") from None
        if not np.isfinite(ts) or ts <= 0:
            raise TargetError(f"ts must be a positive sampling time in seconds, got {ts}")
    min_rows = max(int(min_rows), 2)

    lines = _read_text(path).split("\n")
    h, header = _header(lines, columns, name)
    missing = [c for c in columns if c not in header]
    if missing:
        raise TargetError(f"{name}: missing column(s) {missing}; the file has {header[1:]} (after t); "
                          f"rename the columns or ask for these")
    data = _parse(lines, h, header, name)
    N = data.shape[0]
    if N > MAX_SAMPLES:
        raise TargetError(f"{name}: {N:,} data rows; at most {MAX_SAMPLES:,} samples are read, the cap of synthetic "
                          f"targets (10 h at 200 Hz); cut the record or resample it slower")
    if N < min_rows:
        raise TargetError(f"{name}: {N} data rows after the header, expected at least {min_rows} "
                          f"(one row per sample)")
    idx = [header.index(c) for c in columns]
    used = [0] + idx
    bad = ~np.isfinite(data[:, used])
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise TargetError(
            f"{name}: {int(bad.sum())} NaN/inf value(s) in the columns read, the first at line "
            f"{_line_of_row(lines, h, int(k))} (data row {int(k) + 1}), column {header[used[j]]!r}; "
            f"fill or cut the gaps"
        )
    t = data[:, 0]
    dt = np.diff(t)
    mean = float(np.mean(dt))
    ts_used = mean if ts is None else ts
    if not ts_used > 0:
        raise TargetError(f"{name}: the t column does not increase (mean step {mean:.6g} s); expected one "
                          f"sample per row at increasing times")
    off = np.flatnonzero(np.abs(dt - ts_used) > rtol * ts_used + 1e-12)
    if off.size and ts is None:
        # one odd step moves the mean off every step: point at the first step off the median instead
        med = float(np.median(dt))
        far = np.flatnonzero(np.abs(dt - med) > rtol * med + 1e-12)
        k = int(far[0]) if far.size else int(off[0])
        raise TargetError(
            f"{name}: the time steps are not uniform: {dt[k]:.6g} s to line {_line_of_row(lines, h, k + 1)} "
            f"against the median step {med:.6g} s (mean {mean:.6g} s); resample the file to a uniform step"
        )
    if off.size:
        k = int(off[0])  # the first step off, as an editor would find it
        raise TargetError(
            f"{name}: sampling time {dt[k]:.6g} s at line {_line_of_row(lines, h, k + 1)} differs from ts = "
            f"{ts} s (mean step {mean:.6g} s); resample the file to ts, or give the file's step as ts "
            f"([plant].ts of the problem, --ts of studio identify)"
        )
    return t, data[:, idx], float(ts_used)


def write_csv(path: str | Path, t: ArrayLike, values: ArrayLike, *, columns: Sequence[str],
              comments: Sequence[str] = ()) -> Path:
    """Write ``t`` and ``values`` as a CSV that :func:`read_csv` reads back bit for bit.

    Parameters
    ----------
    path : path-like
    t : array_like, shape (N,)
        Time in s.
    values : array_like, shape (N, k)
        One column per name, time along axis 0.
    columns : sequence of str, length k
        Column names (unique, not ``t``, without ',', '#' or line breaks).
    comments : sequence of str
        Lines written first, each as ``# text``.

    Returns
    -------
    Path
        The file written. Numbers are written as Python ``repr`` (the shortest text that reads back to
        the same float).

    Raises
    ------
    DimensionError
        ``t`` not (N,), ``values`` not (N, k), or k names for a different number of columns.
    TargetError
        A bad column name or comment, or NaN/inf values (the reader would reject the file).
    """
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float)
    columns = [str(c) for c in columns]
    if t.ndim != 1:
        raise DimensionError(f"t has shape {t.shape}, expected (N,)")
    if values.ndim != 2 or values.shape[0] != t.shape[0] or values.shape[1] != len(columns):
        raise DimensionError(f"values has shape {values.shape}, expected ({t.shape[0]}, {len(columns)}): one row "
                             f"per time in t, one column per name in {columns}")
    bad = [c for c in columns if not c.strip() or c != c.strip() or any(ch in c for ch in ",#\r\n")]
    if bad or "t" in columns or len(set(columns)) != len(columns):
        raise TargetError(f"column names {columns} cannot be written: each must be unique, not 't', without "
                          f"surrounding spaces and without ',', '#' or line breaks")
    if any(("\n" in c or "\r" in c) for c in comments):
        raise TargetError("a comment line must not contain a line break; pass one string per line")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(values))):
        raise TargetError("t or values holds NaN/inf, which read_csv would reject; fill or cut the gaps first")
    rows = np.column_stack([t, values]).tolist()
    text = "".join(f"# {c}\n" for c in comments) + ",".join(["t", *columns]) + "\n"
    text += "".join(",".join(map(repr, row)) + "\n" for row in rows)
    path = Path(path)
    path.write_text(text, encoding="utf-8")
    return path
