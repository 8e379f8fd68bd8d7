"""One entry point for signal files in: CSV (:mod:`studio.io.csv`) or MTS RPC III (:mod:`studio.io.rpc3`),
chosen by the file's suffix, with the same return value and the same checks (named channels in the order
asked for, the sampling time, at least ``min_rows`` samples)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import TargetError

__all__ = ["RPC_SUFFIXES", "read_signals"]

#: suffixes read as RPC III time histories (``.rsp`` response, ``.tim`` time history, ``.rpc``)
RPC_SUFFIXES = (".rsp", ".tim", ".rpc", ".rpc3", ".drv")


def read_signals(path: str | Path, columns: Sequence[str], *, ts: float | None = None, rtol: float = 1e-6,
                 min_rows: int = 2) -> tuple[np.ndarray, np.ndarray, float]:
    """``(t (N,), data (N, k), ts)`` of the channels ``columns`` of a CSV or RPC III file.

    CSV: header ``t, <names...>`` (:func:`studio.io.csv.read_csv`). RPC III: channels matched by name
    (``DESC.CHAN_i``), the sampling time from the header (:func:`studio.io.rpc3.read_rpc3`).
    """
    path = Path(path)
    if path.suffix.lower() in RPC_SUFFIXES:
        from .rpc3 import read_rpc3

        t, data, info = read_rpc3(path, channels=list(columns), ts=ts, ts_rtol=rtol)
        if data.shape[0] < min_rows:
            raise TargetError(f"{path.name}: {data.shape[0]} samples; at least {min_rows} are needed")
        return t, data, float(info.Ts)
    from .csv import read_csv

    return read_csv(path, columns, ts=ts, rtol=rtol, min_rows=min_rows)
