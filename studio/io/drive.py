"""Rig I/O: the files a rig run takes from a design, the feed-forward drive and the predicted responses.

- ``drive.csv``: header ``t [s]`` then one column per drive, named as the plant's inputs with the unit in
  brackets (``t [s],x_0 [m]``; read back by :func:`studio.io.csv.read_csv`); one row per sample
  ``t = k Ts``; every number is the shortest decimal that reads back to the same double (Python's
  ``repr``), so the CSV holds the drive to full precision.
- ``drive.tim``: the same drive as an MTS RPC III time history (``TIME_TYPE = DRIVE``), written by
  :func:`studio.io.rpc3.write_rpc3` (float32 samples unless ``storage="int16"``; precision there).
- ``predicted_model.csv``, ``predicted_system.csv``: ``t [s]`` then one column per output (``name [unit]``),
  the responses the design predicts on the design model and on the (true) system.

The functions take plain arrays, names, units and ``Ts`` (no Problem, no Results): the pipeline chooses
what to write. Each file is written under a temporary name in its folder and renamed when complete, so a
failure leaves no half-written file. CSV is written by hand rather than with ``numpy.savetxt`` because
``%.17g`` prints ``0.1`` as ``0.10000000000000001``; ``repr`` is exact and shortest.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from ..errors import DimensionError, TargetError
from .rpc3 import write_rpc3

__all__ = ["DriveFiles", "PredictedFiles", "write_signal_csv", "write_drive", "write_predicted"]


@dataclass(frozen=True)
class DriveFiles:
    """Paths of the written drive: ``csv`` (drive.csv) and ``tim`` (drive.tim, RPC III)."""

    csv: Path
    tim: Path


@dataclass(frozen=True)
class PredictedFiles:
    """Paths of the predicted responses: ``model`` (predicted_model.csv), ``system`` (predicted_system.csv)."""

    model: Path
    system: Path


def _check_names(names, what: str) -> tuple:
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise TargetError(f"{what} must be a sequence of column names, got {names!r}")
    names = tuple(names)
    for nm in names:
        if not isinstance(nm, str) or not nm or nm != nm.strip():
            raise TargetError(f"{what}: {nm!r} is not a usable column name (a non-empty string without outer blanks)")
        if any(c in nm for c in ',"\r\n'):
            raise TargetError(f"{what}: {nm!r} contains a comma, quote or line break, which would break the CSV header")
    if "t" in names:
        raise TargetError(f"{what}: 't' is the time column of the file; rename that signal")
    twice = sorted({nm for nm in names if names.count(nm) > 1})
    if twice:
        raise TargetError(f"{what}: names {twice} repeat; columns are found by name, so each must be unique")
    return names


def _check_signals(data, names: tuple, what: str) -> np.ndarray:
    try:
        x = np.array(data, dtype=float)
    except (TypeError, ValueError):
        raise TargetError(f"{what} must be a numeric (N, {len(names)}) array") from None
    if x.ndim != 2 or x.shape[1] != len(names):
        raise DimensionError(f"{what} has shape {x.shape}, expected (N, {len(names)}): one column per {list(names)}")
    if x.shape[0] == 0:
        raise TargetError(f"{what} has no samples")
    if not np.isfinite(x).all():
        k, j = np.argwhere(~np.isfinite(x))[0]
        raise TargetError(f"{what} has NaN/inf (first at sample {k}, column {names[j]!r}); nothing written")
    return x


def _check_ts(ts) -> float:
    try:
        ts = float(ts)
    except (TypeError, ValueError):
        raise TargetError(f"ts must be a sampling time in seconds, got {ts!r}") from None
    if not (np.isfinite(ts) and ts > 0):
        raise TargetError(f"ts must be a positive finite sampling time in seconds, got {ts!r}")
    return ts


def _check_folder(folder) -> Path:
    folder = Path(folder)
    if not folder.is_dir():
        raise TargetError(f"output folder {str(folder)!r} does not exist; create it first")
    return folder


def _header(names: tuple, units) -> str:
    """``t [s],name [unit],...`` (a name without a unit where ``units`` is None or gives ``""``)."""
    if units is None:
        return ",".join(("t", *names))
    units = tuple(str(u) for u in units)
    if len(units) != len(names):
        raise DimensionError(f"{len(units)} units for {len(names)} columns {list(names)}; give one unit per column")
    bad = [u for u in units if any(c in u for c in ',"[]\r\n#')]
    if bad:
        raise TargetError(f"units {bad} cannot be written in a CSV header (no ',', quotes, brackets, '#' or line "
                          f"breaks)")
    return ",".join(("t [s]", *(f"{n} [{u}]" if u.strip() else n for n, u in zip(names, units))))


def _csv_text(x: np.ndarray, names: tuple, ts: float, units=None) -> str:
    t = np.arange(x.shape[0]) * ts
    rows = np.column_stack([t, x]).tolist()
    lines = [_header(names, units)]
    lines.extend(",".join(map(repr, row)) for row in rows)
    return "\n".join(lines) + "\n"


def _write_tmp(path: Path, text: str) -> Path:
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.tmp"
    try:
        tmp.write_text(text, encoding="utf-8", newline="")
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise TargetError(f"cannot write {str(path)!r}: {exc.strerror or exc}; choose a writable folder") from None
    return tmp


def _commit(tmp: Path, path: Path) -> None:
    try:
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise TargetError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None


def write_signal_csv(path: str | Path, data: ArrayLike, *, names: Sequence[str], ts: float,
                     units: Sequence[str] | None = None) -> Path:
    """Write signals ``data`` (N, k) sampled every ``ts`` s as CSV: header ``t,<names>`` (with ``units``:
    ``t [s],<name [unit]>``), rows ``k Ts, data[k]``.

    Full precision (module doc). Returns the path. Raises :class:`~studio.errors.TargetError` (names,
    NaN/inf, ts, folder) or :class:`~studio.errors.DimensionError` (shape); nothing is written then.
    """
    path = Path(path)
    names = _check_names(names, f"columns of {path.name}")
    x = _check_signals(data, names, path.name)
    ts = _check_ts(ts)
    _check_folder(path.parent)
    text = _csv_text(x, names, ts, units)
    _commit(_write_tmp(path, text), path)
    return path


def write_drive(folder: str | Path, u_ff: ArrayLike, *, names: Sequence[str], units: Sequence[str], ts: float,
                storage: Literal["float32", "int16"] = "float32") -> DriveFiles:
    """Write the feed-forward drive ``u_ff`` (N, m) as ``folder/drive.csv`` and ``folder/drive.tim``.

    Parameters
    ----------
    folder : str or Path
        Existing output folder.
    u_ff : (N, m) array
        Drive of the feed-forward stage (docs/methods.md §2), one column per plant input, in ``units``.
    names : sequence of m str
        The plant's input names: CSV columns and RPC III channel names.
    units : sequence of m str
        Units of the inputs: RPC III ``UNITS.CHAN_i`` and the CSV header (``t [s],x_0 [m]``; a name
        without brackets where the unit is ``""``), which :func:`studio.io.csv.read_csv` reads back.
    ts : float
        Sampling time (s).
    storage : {"float32", "int16"}
        Sample storage of drive.tim (:mod:`studio.io.rpc3`).

    Both files are checked before either is written, and neither is left behind on failure.
    """
    folder = _check_folder(folder)
    names = _check_names(names, "drive names")
    x = _check_signals(u_ff, names, "u_ff")
    ts = _check_ts(ts)
    csv_path, tim_path = folder / "drive.csv", folder / "drive.tim"
    tmp = _write_tmp(csv_path, _csv_text(x, names, ts, units))
    try:
        write_rpc3(tim_path, x, names=names, units=units, ts=ts, storage=storage, time_type="DRIVE")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        _commit(tmp, csv_path)
    except TargetError:
        tim_path.unlink(missing_ok=True)
        raise
    return DriveFiles(csv=csv_path, tim=tim_path)


def write_predicted(folder: str | Path, *, model: ArrayLike, system: ArrayLike, names: Sequence[str], ts: float,
                    units: Sequence[str] | None = None) -> PredictedFiles:
    """Write the predicted responses on the design model and on the system, each (N, p), as
    ``folder/predicted_model.csv`` and ``folder/predicted_system.csv`` (header ``t`` then ``names``,
    the plant's outputs, with their ``units`` in brackets when given)."""
    folder = _check_folder(folder)
    names = _check_names(names, "output names")
    ym = _check_signals(model, names, "the predicted model response")
    ys = _check_signals(system, names, "the predicted system response")
    if ym.shape != ys.shape:
        raise DimensionError(f"the predicted model response has shape {ym.shape}, the system response {ys.shape}; "
                             f"both cover the same samples")
    ts = _check_ts(ts)
    paths = PredictedFiles(model=folder / "predicted_model.csv", system=folder / "predicted_system.csv")
    head_m = _csv_text(ym, names, ts, units)
    tmp_m = _write_tmp(paths.model, head_m)
    try:
        tmp_s = _write_tmp(paths.system, _csv_text(ys, names, ts, units))
    except TargetError:
        tmp_m.unlink(missing_ok=True)
        raise
    _commit(tmp_m, paths.model)
    _commit(tmp_s, paths.system)
    return paths
