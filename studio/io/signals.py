"""One entry point for signal files in: CSV (:mod:`studio.io.csv`) or MTS RPC III (:mod:`studio.io.rpc3`),
chosen by the file's suffix, with the same return value and the same checks (named channels in the order
asked for, the sampling time, at least ``min_rows`` samples). :func:`read_signal_file` also converts
units (the CSV header's ``[unit]``, the RPC III ``UNITS.CHAN_i``) to the units asked for and, with
``resample``, resamples a file of another sampling time; what it did comes back as notes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import DimensionError, TargetError
from .csv import CsvSignals, read_csv_signals, resample_uniform

__all__ = ["RPC_SUFFIXES", "SignalFile", "read_signal_file", "read_signals"]

#: suffixes read as RPC III time histories (``.rsp`` response, ``.tim`` time history, ``.rpc``)
RPC_SUFFIXES = (".rsp", ".tim", ".rpc", ".rpc3", ".drv")

#: what :func:`read_signal_file` returns: ``t``, ``values``, ``ts``, ``units``, ``notes``
SignalFile = CsvSignals


def _rpc(path: Path, columns, *, ts, units, resample, rtol, min_rows) -> SignalFile:
    from .rpc3 import read_rpc3
    from .units import conversion

    t, data, info = read_rpc3(path, channels=list(columns), ts=None if resample else ts, ts_rtol=rtol)
    if data.shape[0] < min_rows:
        raise TargetError(f"{path.name}: {data.shape[0]} samples; at least {min_rows} are needed")
    want = [None] * len(columns) if units is None else [u or None for u in units]
    if len(want) != len(columns):
        raise DimensionError(f"{len(want)} units for {len(columns)} channels {list(columns)}; give one per channel")
    notes, out_units, values = [], [], np.array(data, dtype=float)
    for j, (c, u, w) in enumerate(zip(columns, info.units, want)):
        if not u.strip():
            out_units.append(w or "")
            continue
        f, unit = conversion(u, w, where=f"{path.name}, channel {c!r}")
        out_units.append(unit)
        if f != 1.0:
            values[:, j] *= f
            notes.append(f"{path.name}: channel {c!r} converted from {u} to {unit} (x {f:.6g})")
    ts_file = float(info.Ts)
    if resample and ts is not None and abs(ts_file - ts) > rtol * ts:
        t, values, note = resample_uniform(0.0, values, ts_file, float(ts), name=path.name, min_rows=min_rows)
        notes.append(note)
        ts_file = float(ts)
    return SignalFile(t=t, values=values, ts=ts_file, units=tuple(out_units), notes=tuple(notes))


def read_signal_file(path: str | Path, columns: Sequence[str], *, ts: float | None = None,
                     units: Sequence[str | None] | None = None, resample: bool = False, rtol: float = 1e-6,
                     min_rows: int = 2) -> SignalFile:
    """The channels ``columns`` of a CSV or RPC III file, in ``units``, at ``ts`` (resampled with ``resample``).

    CSV: :func:`studio.io.csv.read_csv_signals` (header ``t, <names...>``, units in brackets). RPC III:
    channels matched by name (``DESC.CHAN_i``), units from ``UNITS.CHAN_i``, the sampling time from the
    header (:func:`studio.io.rpc3.read_rpc3`). ``units``: per channel the unit to return it in (None or
    ``""``: SI); a file's unit of another kind is a :class:`~studio.errors.TargetError`.
    """
    path = Path(path)
    columns = [columns] if isinstance(columns, str) else list(columns)
    if path.suffix.lower() in RPC_SUFFIXES:
        return _rpc(path, columns, ts=ts, units=units, resample=resample, rtol=rtol, min_rows=min_rows)
    return read_csv_signals(path, columns, ts=ts, units=units, resample=resample, rtol=rtol, min_rows=min_rows)


def read_signals(path: str | Path, columns: Sequence[str], *, ts: float | None = None, rtol: float = 1e-6,
                 min_rows: int = 2) -> tuple[np.ndarray, np.ndarray, float]:
    """``(t (N,), data (N, k), ts)`` of the channels ``columns`` of a CSV or RPC III file
    (:func:`read_signal_file` without resampling; units in the file converted to SI)."""
    s = read_signal_file(path, columns, ts=ts, rtol=rtol, min_rows=min_rows)
    return s.t, s.values, s.ts
