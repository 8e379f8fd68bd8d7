"""The one CSV reader of the package (measured targets, identification records) and its writer.

File format, for reading and writing alike::

    # comment lines (and anything after '#' on a line) are ignored, as are blank lines
    t,name_1,name_2,...          header: first column t (time in s), then one unique name per column
    0.000,1.5e-3,-2.0e-4,...     one row of numbers per sample, uniformly spaced in time

UTF-8 text (a leading byte-order mark is accepted), ``\\n`` or ``\\r\\n`` line ends. What lab software
exports is read as well: the time column named ``t``, ``time``, ``t [s]``, ``time (s)`` (or in ms); a unit
in brackets or parentheses after a name (``body_acceleration [m/s^2]``, ``x_0 (mm)``), converted to the unit
asked for (:mod:`studio.io.units`); names in double quotes; ``;`` or tab as the separator (the first of
``;``, tab, ``,`` found in the header line), with decimal commas allowed then (``0,005;1,5e-3``).
:func:`read_csv_signals` also resamples a uniform file of another sampling time to the one asked for
(``scipy.signal.resample_poly``) and returns what it did as notes, for the caller to show.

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

import csv as stdlib_csv
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from studio.errors import DimensionError, TargetError
from studio.files import read_bytes
from studio.io.units import conversion, split_unit
from studio.problem import MAX_SAMPLES

__all__ = ["CsvSignals", "read_csv", "read_csv_signals", "resample_uniform", "write_csv"]


def _content(line: str) -> str:
    """The part of a line before any '#', without surrounding whitespace (and the '\\r' of CRLF files)."""
    return line.split("#", 1)[0].strip()


def _is_blank(line: str) -> bool:
    """Nothing but whitespace and separators before any '#': skipped like an empty line."""
    return not _content(line).strip(",;\t ")


#: bytes allowed per field of a data row: the longest float text (``repr``, 24 characters), a comma, spaces
BYTES_PER_FIELD = 32
#: lines allowed besides the data rows (header, comments, blank lines)
EXTRA_LINES = 100_000
#: names the time column may have (any case), with a unit of time or none (then seconds)
TIME_NAMES = ("t", "time")
#: largest up or down factor of a resampling (scipy.signal.resample_poly's filter grows with it)
MAX_RESAMPLE_FACTOR = 1000


def _byte_cap(name: str):
    """The size cap of a CSV from its head: ``MAX_SAMPLES`` rows of as many fields as its header has."""

    def cap(head: bytes) -> int:
        first = next((ln for ln in head.split(b"\n") if ln.split(b"#", 1)[0].strip(b" \t\r,;")), b"")
        text = first.split(b"#", 1)[0]
        fields = max(max(text.count(b","), text.count(b";"), text.count(b"\t")) + 1, 2)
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


def _separator(header_line: str) -> str:
    """The separator of a file from its header line: ';' or tab where the line has one, else ','."""
    text = _content(header_line)
    for sep in (";", "\t"):
        if sep in text:
            return sep
    return ","


@dataclass(frozen=True)
class _Header:
    line: int  # index of the header line
    sep: str
    names: list  # column names without units, the time column first
    units: list  # unit text per column (None: none given)
    fields: list  # the header fields as written (for messages)


def _header(lines: list[str], columns: list[str], name: str) -> _Header:
    """The header line: separator, names and units; checks the time column first and unique, non-empty names."""
    h = next((i for i, ln in enumerate(lines) if not _is_blank(ln)), None)
    if h is None:
        raise TargetError(f"{name} is empty (no header, no rows); expected a header 't,{','.join(columns)}' "
                          f"and one row of numbers per sample")
    sep = _separator(lines[h])
    fields = [f.strip() for f in next(stdlib_csv.reader([_content(lines[h])], delimiter=sep, skipinitialspace=True))]
    fields = [f[1:-1].strip() if len(f) >= 2 and f[0] == f[-1] and f[0] in "'\"" else f for f in fields]
    split = [split_unit(f) for f in fields]
    names, units = [n for n, _ in split], [u for _, u in split]
    if not names or names[0].lower() not in TIME_NAMES:
        raise TargetError(f"{name}: the first column must be the time ('t', 'time', 't [s]' or 'time [ms]'), found "
                          f"{fields[0] if fields else ''!r} in the header on line {h + 1}: {fields}; put the time "
                          f"column first and name it t")
    if "" in names:
        raise TargetError(f"{name}: the header on line {h + 1} has an empty column name at position "
                          f"{names.index('') + 1}: {fields}; name every column (or remove a trailing separator)")
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise TargetError(f"{name}: the header on line {h + 1} names column(s) {dup} more than once: {fields}; "
                          f"column names must be unique")
    return _Header(line=h, sep=sep, names=names, units=units, fields=fields)


def _data_lines(lines, h):
    """(line number, text) of every data line after the header, in file order."""
    return ((h + 2 + i, ln) for i, ln in enumerate(lines[h + 1 :]) if not _is_blank(ln))


def _line_of_row(lines, h, k) -> int:
    """File line number (1-based) of data row k (0-based)."""
    for i, (lineno, _) in enumerate(_data_lines(lines, h)):
        if i == k:
            return lineno
    return -1  # pragma: no cover - k is always a row that was parsed


def _loadtxt(body, sep):
    try:
        return np.loadtxt(body, delimiter=sep, comments="#", ndmin=2, dtype=float), None
    except ValueError as exc:
        return None, exc


def _body(lines, hd: _Header) -> list[str]:
    """The lines after the header as numbers in C notation: quotes dropped, decimal commas (';' or tab files)
    as points; one line per line, so line numbers stay."""
    body = lines[hd.line + 1 :]
    if any('"' in ln for ln in body):
        body = [ln.replace('"', "") for ln in body]
    if hd.sep != ",":
        body = [ln.replace(",", ".") for ln in body]
    return body


def _parse(lines, hd: _Header, name) -> np.ndarray:
    """The numbers after the header, (N, len(header))."""
    header, n, sep = hd.names, len(hd.names), hd.sep
    body = _body(lines, hd)
    if not any(not _is_blank(ln) for ln in body):
        return np.zeros((0, n))
    data, exc = _loadtxt(body, sep)
    if data is None:  # one retry with whitespace-only and separator-only lines emptied (line numbers kept)
        data, exc = _loadtxt(["" if _is_blank(ln) else ln for ln in body], sep)
    if data is not None and data.shape[1] == n:
        return data
    shown = {",": "','", ";": "';'", "\t": "tab"}[sep]
    for lineno, ln in _data_lines([*lines[: hd.line + 1], *body], hd.line):
        fields = _content(ln).split(sep)
        if len(fields) != n:
            raise TargetError(f"{name}: line {lineno} has {len(fields)} fields, the header has {n} ({header}, "
                              f"{shown}-separated); every row needs one number per column")
        for col, f in zip(header, fields):
            try:
                float(f)
            except ValueError:
                what = "an empty field" if not f.strip() else f"{f.strip()!r}"
                raise TargetError(f"{name}: line {lineno}, column {col!r}: {what} is not a number; every entry "
                                  f"after the header must be a number") from None
    raise TargetError(f"{name}: cannot read the numbers after the header ({exc}); every entry after the header "
                      f"must be a decimal number")


@dataclass(frozen=True)
class CsvSignals:
    """What :func:`read_csv_signals` read: ``t`` (N,) in s, ``values`` (N, k) in ``units``, the sampling
    time ``ts`` (s) and ``notes``: one sentence per thing done to the file's numbers (units converted,
    resampled, columns not read), for the caller to show."""

    t: np.ndarray
    values: np.ndarray
    ts: float
    units: tuple
    notes: tuple = ()


def _resample_factors(ts_file: float, ts: float, name: str) -> tuple[int, int]:
    """``(up, down)`` with ``up/down = ts_file/ts`` (rates fs = 1/ts) to 1e-6, each at most MAX_RESAMPLE_FACTOR."""
    ratio = ts_file / ts
    frac = Fraction(ratio).limit_denominator(MAX_RESAMPLE_FACTOR)
    up, down = frac.numerator, frac.denominator
    if up == 0 or up > MAX_RESAMPLE_FACTOR or abs(up / down - ratio) > 1e-6 * ratio:
        raise TargetError(
            f"{name}: the file is sampled at {1 / ts_file:.6g} Hz (step {ts_file:.6g} s), the problem at "
            f"{1 / ts:.6g} Hz (ts = {ts:g} s); their ratio {ratio:.8g} is not a fraction up/down with up and down "
            f"at most {MAX_RESAMPLE_FACTOR}, so the file is not resampled; resample it to ts yourself, or set ts "
            f"to the file's step"
        )
    return up, down


def resample_uniform(t0: float, values: np.ndarray, ts_file: float, ts: float, *, name: str,
                     min_rows: int = 2) -> tuple[np.ndarray, np.ndarray, str]:
    """``(t, values, note)``: uniformly sampled ``values`` (N, k) at step ``ts_file`` resampled to step ``ts``
    with ``scipy.signal.resample_poly`` (``up/down = ts_file/ts``, :func:`_resample_factors`; its
    anti-aliasing FIR, line padding at the ends), ``t = t0 + k ts``, and the note saying so."""
    from scipy.signal import resample_poly

    N = values.shape[0]
    up, down = _resample_factors(ts_file, ts, name)
    n_out = -(-N * up // down)
    if n_out > MAX_SAMPLES:
        raise TargetError(f"{name}: resampled to ts = {ts:g} s it has {n_out:,} samples; at most {MAX_SAMPLES:,} "
                          f"are read; cut the record")
    if n_out < min_rows:
        raise TargetError(f"{name}: resampled to ts = {ts:g} s it has {n_out} samples, expected at least "
                          f"{min_rows}; give a longer record")
    out = resample_poly(np.asarray(values, dtype=float), up, down, axis=0, padtype="line")[:n_out]
    note = (f"{name}: resampled from {1 / ts_file:.6g} Hz to {1 / ts:.6g} Hz (scipy.signal.resample_poly, "
            f"up {up}, down {down}): {N} -> {n_out} samples")
    return float(t0) + np.arange(n_out) * ts, out, note


def read_csv_signals(path: str | Path, columns: Sequence[str], *, ts: float | None = None,
                     units: Sequence[str | None] | None = None, resample: bool = False, rtol: float = 1e-6,
                     min_rows: int = 2) -> CsvSignals:
    """Read named columns of a CSV file with a time column (the formats in the module docstring).

    Parameters
    ----------
    path : path-like
    columns : sequence of str
        Names of the columns to return, in this order (each must be in the header, without its unit).
    ts : float, optional
        Expected sampling time in s; default the mean step of the time column. Either way every step
        must equal the file's step to ``rtol * ts + 1e-12`` s.
    units : sequence of str or None, optional
        Per column, the unit to return it in (e.g. the plant output's ``"m/s^2"``). A column whose header
        gives a unit is converted to it (:func:`studio.io.units.conversion`; a unit of another kind is an
        error); a column without a unit in the header is taken to be in it. None or ``""`` for a column:
        a header unit is converted to SI.
    resample : bool
        With ``ts``: a file uniformly sampled at another step is resampled to ``ts`` with
        ``scipy.signal.resample_poly`` (factor ``up/down = file step / ts``, each at most
        :data:`MAX_RESAMPLE_FACTOR`; line padding at the ends) instead of refused.
    rtol : float
        Relative tolerance of the sampling-time check (default 1e-6).
    min_rows : int
        Fewest data rows accepted (at least 2, which the sampling time needs), before resampling.

    Raises
    ------
    TargetError
        Missing or empty file; bytes that are not UTF-8; no time column first in the header, an empty or
        duplicated column name; a requested column that is missing (the message lists the file's
        columns); a unit not known or of another kind than asked for; a row with a different number of
        fields than the header or a non-numeric entry (which line); NaN/inf in ``t`` or a requested column
        (which line, which column); fewer than ``min_rows`` rows; non-uniform time steps (which line);
        steps different from ``ts`` (without ``resample``) or a ratio of steps that is no small fraction.
    """
    path = Path(path)
    name = path.name
    if isinstance(columns, str):
        columns = [columns]
    columns = [str(c) for c in columns]
    if not columns:
        raise TargetError(f"name at least one column to read from {name}")
    want_units = [None] * len(columns) if units is None else [u or None for u in units]
    if len(want_units) != len(columns):
        raise DimensionError(f"{len(want_units)} units for {len(columns)} columns {columns}; give one unit per column")
    if ts is not None:
        try:
            ts = float(ts)
        except (TypeError, ValueError):
            raise TargetError(f"ts must be a number of seconds, got {ts!r}") from None
        if not np.isfinite(ts) or ts <= 0:
            raise TargetError(f"ts must be a positive sampling time in seconds, got {ts}")
    min_rows = max(int(min_rows), 2)

    lines = _read_text(path).split("\n")
    hd = _header(lines, columns, name)
    header, h = hd.names, hd.line
    missing = [c for c in columns if c not in header]
    if missing:
        raise TargetError(f"{name}: missing column(s) {missing}; the file has {header[1:]} (after the time); "
                          f"rename the columns or ask for these")
    idx = [header.index(c) for c in columns]
    t_factor = 1.0
    if hd.units[0] is not None:  # the time column's unit: s, ms, ...
        t_factor, _ = conversion(hd.units[0], "s", where=f"{name}, time column {hd.fields[0]!r}")
    factors, out_units, notes = [], [], []
    if t_factor != 1.0:
        notes.append(f"{name}: time column in {hd.units[0]}, converted to s")
    if hd.sep != ",":
        notes.append(f"{name}: {'tab' if hd.sep == chr(9) else repr(hd.sep)}-separated"
                     + (", decimal commas read" if any("," in ln for ln in lines[h + 1 : h + 50]) else ""))
    for c, j, want in zip(columns, idx, want_units):
        if hd.units[j] is None:
            factors.append(1.0)
            out_units.append(want or "")
            continue
        f, u = conversion(hd.units[j], want, where=f"{name}, column {hd.fields[j]!r}")
        factors.append(f)
        out_units.append(u)
        if f != 1.0:
            notes.append(f"{name}: column {c!r} converted from {hd.units[j]} to {u} (x {f:.6g})")
    extra = [hd.fields[j] for j in range(1, len(header)) if j not in idx]
    if extra:
        notes.append(f"{name}: ignored column(s) {', '.join(extra)}; read {', '.join(columns)}")

    data = _parse(lines, hd, name)
    N = data.shape[0]
    if N > MAX_SAMPLES:
        raise TargetError(f"{name}: {N:,} data rows; at most {MAX_SAMPLES:,} samples are read, the cap of synthetic "
                          f"targets (10 h at 200 Hz); cut the record or resample it slower")
    if N < min_rows:
        raise TargetError(f"{name}: {N} data rows after the header, expected at least {min_rows} "
                          f"(one row per sample)")
    used = [0] + idx
    bad = ~np.isfinite(data[:, used])
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise TargetError(
            f"{name}: {int(bad.sum())} NaN/inf value(s) in the columns read, the first at line "
            f"{_line_of_row(lines, h, int(k))} (data row {int(k) + 1}), column {header[used[j]]!r}; "
            f"fill or cut the gaps"
        )
    t = data[:, 0] * t_factor if t_factor != 1.0 else data[:, 0]
    dt = np.diff(t)
    mean = float(np.mean(dt))
    if not mean > 0:
        raise TargetError(f"{name}: the time column does not increase (mean step {mean:.6g} s); expected one "
                          f"sample per row at increasing times")
    other_rate = ts is not None and resample and abs(mean - ts) > rtol * ts + 1e-12
    ts_used = mean if (ts is None or other_rate) else ts
    off = np.flatnonzero(np.abs(dt - ts_used) > rtol * ts_used + 1e-12)
    if off.size and (ts is None or other_rate):
        # one odd step moves the mean off every step: point at the first step off the median instead
        med = float(np.median(dt))
        far = np.flatnonzero(np.abs(dt - med) > rtol * med + 1e-12)
        k = int(far[0]) if far.size else int(off[0])
        raise TargetError(
            f"{name}: the time steps are not uniform: {dt[k]:.6g} s to line {_line_of_row(lines, h, k + 1)} "
            f"against the median step {med:.6g} s (mean {mean:.6g} s); resample the file to a uniform step"
            + (" (only a uniform file is resampled to ts)" if other_rate else "")
        )
    if off.size:
        k = int(off[0])  # the first step off, as an editor would find it
        raise TargetError(
            f"{name}: sampling time {dt[k]:.6g} s at line {_line_of_row(lines, h, k + 1)} differs from ts = "
            f"{ts} s (mean step {mean:.6g} s); resample the file to ts, or give the file's step as ts "
            f"([plant].ts of the problem, --ts of studio identify)"
        )
    values = data[:, idx] * np.asarray(factors) if any(f != 1.0 for f in factors) else data[:, idx]
    if other_rate:
        t, values, note = resample_uniform(t[0], values, mean, ts, name=name, min_rows=min_rows)
        notes.append(note)
        ts_used = ts
    return CsvSignals(t=t, values=values, ts=float(ts_used), units=tuple(out_units), notes=tuple(notes))


def read_csv(path: str | Path, columns: Sequence[str], *, ts: float | None = None, rtol: float = 1e-6,
             min_rows: int = 2) -> tuple[np.ndarray, np.ndarray, float]:
    """``(t (N,), values (N, len(columns)), ts)`` of a CSV file: :func:`read_csv_signals` without units asked
    for (a unit in the header is converted to SI) and without resampling (a step other than ``ts`` is an
    error). Raises :class:`~studio.errors.TargetError` as :func:`read_csv_signals` does."""
    s = read_csv_signals(path, columns, ts=ts, rtol=rtol, min_rows=min_rows)
    return s.t, s.values, s.ts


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
