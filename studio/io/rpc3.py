"""Rig I/O: MTS RPC III time histories (``.rsp``, ``.tim``, ``.rpc``) in and out.

RPC III is the time-history format of MTS rig controllers: a header of 128-byte key/value records
(``FORMAT``, ``NUM_HEADER_BLOCKS``, ``NUM_PARAMS`` first, then ``DELTA_T``, ``CHANNELS``, ``DESC.CHAN_i``,
``UNITS.CHAN_i``, ``SCALE.CHAN_i``, ...) in 512-byte blocks, followed by the samples of all channels,
multiplexed in groups of ``PTS_PER_GROUP`` points and stored either as 16-bit integers (``SHORT_INTEGER``,
value = ``SCALE.CHAN_i`` x integer) or as 32-bit floats (``FLOATING_POINT``).

The binary layout is read and written by the ``rpc3-file`` package (import ``rpc3``). This module owns
what the studio needs around it: channels matched by name, the sampling time checked against the
problem's, errors of the :class:`~studio.errors.TargetError` family, and the handling of these traits
of ``rpc3-file`` 1.0.0rc6 (read off its source):

- ``rpc3.write`` appends ``.rpc`` to every suffix other than ``.rpc``/``.rpc3``/``.rsp``. Files are
  written under a temporary ``.rpc`` name next to the target, read back and compared, and only then
  renamed onto the requested path, so ``drive.tim`` stays ``drive.tim`` and a failed write leaves nothing.
- It draws a tqdm progress bar on every read and write; the bar is switched off around each call.
- A header number is parsed as a float only if its text contains ``"."``: the ``str()`` of ``1e-05``
  comes back as the string ``"1e-05"`` and breaks the reader (``DELTA_T``) or the integer rescaling
  (``SCALE.CHAN_i``). Those records are written here with an explicit decimal point (``1.0e-05``), which
  reads back to the same double.
- ``strip=True`` drops trailing samples equal to the last one in files without a ``SAMPLES`` record, a
  guess that would shorten a drive ending at rest. Files are read with ``strip=False``: ``SAMPLES``
  points if the header has that record, else ``FRAMES * PTS_PER_FRAME`` (the length RPC III defines).
- The reader warns (it does not fail) on bytes after the data region and on a partially filled last
  group; such warnings are kept in :attr:`RpcInfo.notes` instead of being emitted.

Precision of a write (``storage``)
----------------------------------
``"float32"`` (default): every sample is rounded to the nearest float32, ``|x̂ - x| <= 2⁻²⁴ |x|``
(6.0e-8 relative) for ``|x| >= 1.2e-38`` (below: ``<= 2⁻¹⁵⁰`` absolute). ``"int16"``, the SHORT_INTEGER
file some rig controllers insist on: ``SCALE = max|x| / 32752`` per channel, and
``|x̂ - x| <= SCALE / 2 + 2⁻²³ |x|``, i.e. 1.53e-5 of the channel's full scale. :func:`storage_error_bound`
gives the bound per sample; every write is read back and checked against it.
"""

from __future__ import annotations

import os
import threading
import uuid
import warnings
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Literal

import numpy as np
import rpc3
import rpc3.rpc3 as _rpc3_module
from numpy.typing import ArrayLike

from ..discretize import readonly
from ..errors import DimensionError, TargetError
from ..files import open_regular
from ..problem import MAX_SAMPLES

__all__ = [
    "RpcInfo",
    "read_rpc3",
    "write_rpc3",
    "storage_error_bound",
    "STORAGES",
    "TIME_TYPES",
    "INT16_FULL_SCALE",
]

#: Sample storage of a written file: 32-bit float or 16-bit integer times a per-channel scale.
STORAGES = ("float32", "int16")
#: ``TIME_TYPE`` header values written: a response (measured or predicted) or a drive for the actuators.
TIME_TYPES = ("RESPONSE", "DRIVE")
#: Largest integer of a SHORT_INTEGER channel (``INT_FULL_SCALE`` of rpc3-file: 2**15 - 16).
INT16_FULL_SCALE = 2**15 - 16
#: Largest length in bytes of a header value (channel name, unit): the record has 96 bytes for it.
_MAX_TEXT_BYTES = 96
#: Float32 rounding: half a unit in the last place relative, and the smallest subnormal step / 2.
_F32_REL = 2.0**-24
_F32_ABS = 2.0**-150

# The progress-bar switch of rpc3-file is a module global; reads and writes toggle it under one lock.
_LOCK = threading.Lock()


@dataclass(frozen=True)
class RpcInfo:
    """What an RPC III file said about the channels returned by :func:`read_rpc3`.

    Attributes
    ----------
    path : Path
    channels : tuple of str
        Names of the returned columns, in their order (``DESC.CHAN_i``).
    units : tuple of str
        Units of the returned columns (``UNITS.CHAN_i``).
    Ts : float
        Sampling time from the header (``DELTA_T``), s.
    n_samples : int
    storage : {"float32", "int16"}
    quantum : tuple of float
        Per returned column, the integer step ``SCALE.CHAN_i`` of an ``"int16"`` file (error <= half of
        it); 0.0 for ``"float32"`` (error relative, 2⁻²⁴).
    time_type : str
        ``TIME_TYPE`` of the header (``"RESPONSE"``, ``"DRIVE"``, ...) or ``""``.
    file_channels : tuple of str
        All channels of the file, in file order.
    header : mapping
        Every header record, as parsed by rpc3-file.
    notes : tuple of str
        Warnings of the reader (extra bytes after the data, partial last group).
    """

    path: Path
    channels: tuple
    units: tuple
    Ts: float
    n_samples: int
    storage: str
    quantum: tuple
    time_type: str
    file_channels: tuple
    header: Mapping = field(default_factory=dict)
    notes: tuple = ()


@dataclass(frozen=True)
class _Raw:
    data: np.ndarray
    names: tuple
    units: tuple
    dt: float
    storage: str
    quantum: tuple
    params: dict
    notes: tuple


@contextmanager
def _quiet():
    """No progress bar, and the reader's warnings recorded instead of emitted."""
    with _LOCK:
        saved = _rpc3_module.progressbar
        _rpc3_module.progressbar = False
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                yield caught
        finally:
            _rpc3_module.progressbar = saved


def _header_float(x: float) -> str:
    """Shortest round-trip text of ``x`` with a decimal point (``1e-05`` -> ``1.0e-05``), see module doc."""
    r = repr(float(x))
    return r if "." in r else r.replace("e", ".0e")


def storage_error_bound(data: ArrayLike, *, storage: str = "float32") -> np.ndarray:
    """Largest error ``|x̂ - x|`` per sample of writing ``data`` (N, k) with ``storage`` (module doc)."""
    x = np.asarray(data, dtype=float)
    if storage == "float32":
        return _F32_REL * np.abs(x) + _F32_ABS
    if storage == "int16":
        scale = _int16_scales(x)
        return 0.5 * scale[None, :] + 2.0 * _F32_REL * np.abs(x) + _F32_ABS
    raise TargetError(f"RPC III storage {storage!r} is unknown; choose from {list(STORAGES)}")


def _int16_scales(x: np.ndarray) -> np.ndarray:
    # the same rule as rpc3-file: SCALE = max|x| / INT_FULL_SCALE, 1.0 for a channel that is all zeros
    s = np.max(np.abs(x), axis=0) / INT16_FULL_SCALE
    return np.where(s == 0.0, 1.0, s)


def _check_texts(what: str, values, count: int | None, *, allow_empty: bool) -> tuple:
    if isinstance(values, str) or not isinstance(values, Sequence):
        raise TargetError(f"RPC III {what} must be a sequence of strings (one per channel), got {values!r}")
    values = tuple(values)
    if count is not None and len(values) != count:
        raise DimensionError(f"RPC III {what}: {len(values)} given for {count} channels (columns of the data)")
    for v in values:
        if not isinstance(v, str):
            raise TargetError(f"RPC III {what}: {v!r} is not a string")
        if not v and not allow_empty:
            raise TargetError(f"RPC III {what}: an empty name was given; every channel needs a name")
        if v != v.strip() or "\0" in v:
            raise TargetError(f"RPC III {what}: {v!r} has leading/trailing blanks or a NUL, which the file format "
                              f"strips on reading; remove them")
        try:
            size = len(v.encode("latin-1"))
        except UnicodeEncodeError:
            raise TargetError(f"RPC III {what}: {v!r} has characters outside Latin-1, which the header cannot "
                              f"hold; use plain ASCII names") from None
        if size > _MAX_TEXT_BYTES:
            raise TargetError(f"RPC III {what}: {v!r} has {size} bytes, a header record holds at most "
                              f"{_MAX_TEXT_BYTES}; shorten it")
    return values


def _check_ts(ts, what="ts") -> float:
    try:
        ts = float(ts)
    except (TypeError, ValueError):
        raise TargetError(f"{what} must be a sampling time in seconds, got {ts!r}") from None
    if not (np.isfinite(ts) and ts > 0):
        raise TargetError(f"{what} must be a positive finite sampling time in seconds, got {ts!r}")
    return ts


def _header_blocks(head: bytes) -> int | None:
    """``NUM_HEADER_BLOCKS`` from the second 128-byte record, if it is there and is an integer."""
    rec = head[128:256]
    if len(rec) < 128 or rec[:32].split(b"\0")[0].strip() != b"NUM_HEADER_BLOCKS":
        return None
    try:
        return int(rec[32:].split(b"\0")[0].strip())
    except ValueError:
        return None


def _header_records(fh, blocks: int) -> dict:
    """``{key: text}`` of the header records (128 bytes each) of the first ``blocks`` 512-byte blocks."""
    fh.seek(0)
    raw = fh.read(512 * blocks)
    recs = {}
    for i in range(0, len(raw) - 127, 128):
        key = raw[i:i + 32].split(b"\0")[0].strip().decode("latin-1")
        if key:
            recs[key] = raw[i + 32:i + 128].split(b"\0")[0].strip().decode("latin-1")
    return recs


def _header_int(recs: dict, key: str) -> int | None:
    try:
        return int(float(recs[key]))
    except (KeyError, ValueError, OverflowError):
        return None


#: most header blocks read (512 bytes each; a file of 1000 channels needs about 800)
_MAX_HEADER_BLOCKS = 4096


def _check_length(name: str, fh, size: int, blocks: int | None) -> None:
    """Refuse a file whose header announces more than ``MAX_SAMPLES`` samples, or whose size exceeds what
    that many samples of its channels take, before the samples are read."""
    recs = _header_records(fh, min(blocks or 1, _MAX_HEADER_BLOCKS))
    chans = max(_header_int(recs, "CHANNELS") or 1, 1)
    samples = _header_int(recs, "SAMPLES")
    frames, per_frame = _header_int(recs, "FRAMES"), _header_int(recs, "PTS_PER_FRAME")
    if samples is None and frames is not None and per_frame is not None:
        samples = frames * per_frame
    why = "the cap of synthetic targets (10 h at 200 Hz); cut the record or resample it slower"
    if samples is not None and samples > MAX_SAMPLES:
        raise TargetError(f"RPC III file {name!r} announces {samples:,} samples per channel; at most {MAX_SAMPLES:,} "
                          f"are read, {why}")
    group = max(_header_int(recs, "PTS_PER_GROUP") or 0, 0)
    cap = 512 * (blocks or 1) + (MAX_SAMPLES + group + 1) * chans * 4
    if size > cap:
        raise TargetError(f"RPC III file {name!r} has {size:,} bytes, more than {MAX_SAMPLES:,} samples of its "
                          f"{chans} channel(s) take ({cap:,} bytes); at most {MAX_SAMPLES:,} samples are read, {why}")


def _read_raw(path: Path) -> _Raw:
    name = str(path)
    fd = open_regular(path, what="RPC III file", error=TargetError,
                      hint="check the path (relative paths in a problem file are relative to that file)")
    try:
        with os.fdopen(fd, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            head = fh.read(256)
            if head[:32].split(b"\0")[0].strip() == b"FORMAT":
                _check_length(name, fh, size, _header_blocks(head))
    except OSError as exc:
        raise TargetError(f"cannot read RPC III file {name!r}: {exc.strerror or exc}; check its permissions") from None
    if not head:
        raise TargetError(f"RPC III file {name!r} is empty (0 bytes); export the time history again")
    if head[:32].split(b"\0")[0].strip() != b"FORMAT":
        raise TargetError(
            f"{name!r} is not an RPC III time history: it does not begin with the FORMAT header record "
            f"(first bytes {head[:16]!r}); expected an MTS RPC III binary file (.rsp, .tim, .rpc)"
        )
    blocks = _header_blocks(head)
    if blocks is not None and 0 < blocks and size < 512 * blocks:
        raise TargetError(
            f"RPC III file {name!r} is truncated: its header announces {512 * blocks} header bytes, the file has "
            f"{size} bytes; copy or export the file again"
        )
    try:
        with _quiet() as caught:
            chans, params = rpc3.read(name, strip=False)
    except rpc3.FileFormatError as exc:
        if "truncated" in str(exc).lower():
            raise TargetError(
                f"RPC III file {name!r} is truncated: its header announces more samples than the {size} bytes "
                f"it holds; copy or export the file again"
            ) from None
        raise TargetError(
            f"{name!r} is not a readable RPC III time history: {exc}; expected a binary little-endian "
            f"TIME_HISTORY file with SHORT_INTEGER or FLOATING_POINT samples"
        ) from None
    except OSError as exc:
        raise TargetError(f"cannot read RPC III file {name!r}: {exc.strerror or exc}; check its permissions") from None
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise TargetError(
            f"RPC III file {name!r} has a damaged or incomplete header ({type(exc).__name__}: {exc}); each channel "
            f"needs DESC/UNITS/SCALE records and the numbers DELTA_T, FRAMES, PTS_PER_FRAME, PTS_PER_GROUP"
        ) from None
    notes = tuple(str(w.message) for w in caught)
    if not chans:
        raise TargetError(f"RPC III file {name!r} holds no channels (CHANNELS = 0)")
    data = np.column_stack([np.asarray(ch.data, dtype=float) for ch in chans])
    if data.shape[0] == 0:
        raise TargetError(f"RPC III file {name!r} holds no samples")
    storage = "int16" if params.get("DATA_TYPE", "SHORT_INTEGER") == "SHORT_INTEGER" else "float32"
    quantum = tuple(float(ch.resolution) if storage == "int16" else 0.0 for ch in chans)
    return _Raw(
        data=data, names=tuple(str(ch.name) for ch in chans), units=tuple(str(ch.unit) for ch in chans),
        dt=float(params["DELTA_T"]), storage=storage, quantum=quantum, params=dict(params), notes=notes,
    )


def read_rpc3(path: str | Path, *, channels: Sequence[str] | None = None, ts: float | None = None,
              ts_rtol: float = 1e-6) -> tuple[np.ndarray, np.ndarray, RpcInfo]:
    """Read an RPC III time history: the channels named ``channels``, in that order.

    Parameters
    ----------
    path : str or Path
    channels : sequence of str, optional
        Channel names (``DESC.CHAN_i``) to return, e.g. the plant's outputs; default all, in file order.
    ts : float, optional
        Expected sampling time (s); the header's ``DELTA_T`` must agree within ``ts_rtol`` (relative;
        1e-6 keeps the clock drift below 0.1 sample over 1e5 samples).

    Returns
    -------
    t : (N,) array, ``k * DELTA_T`` (s)
    data : (N, k) array, float64 values of the stored samples (precision: module doc)
    info : RpcInfo

    Raises
    ------
    TargetError
        Missing, unreadable, empty, truncated or non-RPC file; a requested channel missing (the message
        lists the file's channels) or present twice; a different sampling time; NaN/inf samples.
    """
    path = Path(path)
    raw = _read_raw(path)
    name = path.name
    if ts is not None:
        ts = _check_ts(ts)
        if abs(raw.dt - ts) > float(ts_rtol) * ts:
            raise TargetError(
                f"{name} is sampled at DELTA_T = {raw.dt:.9g} s, expected ts = {ts:.9g} s; resample the file to "
                f"ts or run the problem at ts = {raw.dt:.9g} s"
            )
    if channels is None:
        idx = list(range(len(raw.names)))
    else:
        if isinstance(channels, str) or not isinstance(channels, Sequence):
            raise TargetError(f"channels must be a sequence of channel names, got {channels!r}")
        channels = tuple(channels)
        twice = sorted({c for c in channels if channels.count(c) > 1})
        if twice:
            raise TargetError(f"channel(s) {twice} requested more than once from {name}; name each channel once")
        missing = [c for c in channels if c not in raw.names]
        if missing:
            raise TargetError(
                f"{name} has no channel(s) {missing}; its channels are {list(raw.names)}. Rename the channels "
                f"in the file (DESC.CHAN_i) or the signals of the problem so that they match"
            )
        ambiguous = [c for c in channels if raw.names.count(c) > 1]
        if ambiguous:
            raise TargetError(
                f"{name} has several channels named {ambiguous}; its channels are {list(raw.names)}. Give each "
                f"channel a unique name"
            )
        idx = [raw.names.index(c) for c in channels]
    data = raw.data[:, idx]
    bad = ~np.isfinite(data)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise TargetError(
            f"{name} has {int(bad.sum())} NaN/inf samples (first at sample {k}, channel {raw.names[idx[j]]!r}); "
            f"fill or cut the gaps before using it"
        )
    N = data.shape[0]
    info = RpcInfo(
        path=path,
        channels=tuple(raw.names[i] for i in idx),
        units=tuple(raw.units[i] for i in idx),
        Ts=raw.dt,
        n_samples=N,
        storage=raw.storage,
        quantum=tuple(raw.quantum[i] for i in idx),
        time_type=str(raw.params.get("TIME_TYPE", "")),
        file_channels=raw.names,
        header=MappingProxyType(raw.params),
        notes=raw.notes,
    )
    return readonly(np.arange(N) * raw.dt), readonly(data), info


def write_rpc3(path: str | Path, data: ArrayLike, *, names: Sequence[str], units: Sequence[str], ts: float,
               storage: Literal["float32", "int16"] = "float32",
               time_type: Literal["RESPONSE", "DRIVE"] = "RESPONSE") -> Path:
    """Write ``data`` (N, k) as an RPC III time history at exactly ``path`` (any suffix: .tim, .rsp, ...).

    Parameters
    ----------
    data : (N, k) array
        One column per channel, in the channels' units, sampled every ``ts`` seconds from t = 0.
    names, units : sequences of k str
        ``DESC.CHAN_i`` (unique, non-empty) and ``UNITS.CHAN_i``; Latin-1, at most 96 bytes each.
    ts : float
        Sampling time (s), stored as ``DELTA_T`` (round-trip exact).
    storage : {"float32", "int16"}
        Sample storage and with it the precision (module doc, :func:`storage_error_bound`).
    time_type : {"RESPONSE", "DRIVE"}

    Returns
    -------
    Path of the written file. It replaces an existing file only once the new one has been written, read
    back and found equal to ``data`` within the precision bound; on any failure nothing is left behind.

    Raises
    ------
    DimensionError
        ``data`` not (N, k) with k = ``len(names)``.
    TargetError
        NaN/inf or (float32) out-of-range samples, bad names/units/ts/storage, an unwritable folder.
    """
    path = Path(path)
    if storage not in STORAGES:
        raise TargetError(f"RPC III storage {storage!r} is unknown; choose from {list(STORAGES)}")
    if time_type not in TIME_TYPES:
        raise TargetError(f"RPC III time_type {time_type!r} is unknown; choose from {list(TIME_TYPES)}")
    names = _check_texts("channel names", names, None, allow_empty=False)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise TargetError(f"RPC III channel names must be unique (channels are found by name); {twice} repeat")
    units = _check_texts("units", units, len(names), allow_empty=True)
    ts = _check_ts(ts)
    try:
        x = np.array(data, dtype=float)
    except (TypeError, ValueError):
        raise TargetError("RPC III data must be a numeric (N, k) array") from None
    if x.ndim != 2 or x.shape[1] != len(names):
        raise DimensionError(
            f"RPC III data has shape {x.shape}, expected (N, {len(names)}): one column per channel {list(names)}"
        )
    if x.shape[0] == 0 or x.shape[1] == 0:
        raise TargetError(f"RPC III data has shape {x.shape}; at least one sample and one channel are needed")
    if not np.isfinite(x).all():
        k, j = np.argwhere(~np.isfinite(x))[0]
        raise TargetError(f"RPC III data has NaN/inf (first at sample {k}, channel {names[j]!r}); nothing written")
    big = float(np.finfo(np.float32).max)
    if storage == "float32" and np.max(np.abs(x)) > big:
        raise TargetError(f"RPC III data exceeds the float32 range ({big:.3g}); rescale the units")
    if not path.parent.is_dir():
        raise TargetError(f"cannot write {str(path)!r}: the folder {str(path.parent)!r} does not exist")
    if path.is_dir():
        raise TargetError(f"cannot write {str(path)!r}: it is a folder")

    extra = {"DELTA_T": _header_float(ts), "TIME_TYPE": time_type}
    if storage == "int16":
        for i, s in enumerate(_int16_scales(x), 1):
            extra[f"SCALE.CHAN_{i}"] = _header_float(s)
    for i in range(1, x.shape[1] + 1):
        extra[f"LOWER_LIMIT.CHAN_{i}"] = _header_float(x[:, i - 1].min())
        extra[f"UPPER_LIMIT.CHAN_{i}"] = _header_float(x[:, i - 1].max())
    chans = [rpc3.Channel(nm, un, dt=ts, data=x[:, j]) for j, (nm, un) in enumerate(zip(names, units))]
    # a .rpc suffix, so that rpc3-file writes this very name (module doc)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.rpc"
    try:
        with _quiet():
            rpc3.write(str(tmp), chans, datatype=int if storage == "int16" else float, overwrite=False,
                       extra_params=extra)
        if not tmp.is_file():
            raise TargetError(f"the RPC III writer did not create {str(tmp)!r}; nothing written to {str(path)!r}")
        back = _read_raw(tmp)
        err = np.abs(back.data - x) if back.data.shape == x.shape else np.array([np.inf])
        if (back.names != names or back.units != units or back.dt != ts or back.storage != storage
                or not np.all(err <= storage_error_bound(x, storage=storage))):
            raise TargetError(
                f"the RPC III file written for {str(path)!r} does not read back as written (names, units, "
                f"DELTA_T, storage or samples beyond the {storage} precision); nothing written"
            )
        os.replace(tmp, path)
    except OSError as exc:
        raise TargetError(f"cannot write {str(path)!r}: {exc.strerror or exc}; choose a writable folder") from None
    finally:
        tmp.unlink(missing_ok=True)
    return path
