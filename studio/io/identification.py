"""Files of the *identify* stage: records in, identified models out (layer *io*).

* :func:`read_record` -- a noise-run record (CSV ``t, inputs..., outputs...``, via the one reader
  :func:`studio.io.csv.read_csv`);
* :func:`save_model` / :func:`load_model` -- ``model.npz`` (A, B, C, D, Ts and the decisions);
  :func:`plant_fragment` -- the ``[plant]`` TOML fragment holding the model;
* :func:`identify_record` + :func:`write_identification` + :func:`identification_text` -- ``studio
  identify``: ``model.npz``, ``plant.toml``, ``validation.png``, ``identification.json`` and the printed
  summary;

A problem whose ``[plant]`` names a record (``identify = "FILE.csv"``) is identified once by
:func:`studio.pipeline.identification_of`, which calls :func:`identify_record`; the result travels in the
run's results.

The algorithm itself (:func:`studio.identify.identify`, :func:`studio.identify.validate`) takes arrays
and knows no files.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from studio.errors import TargetError
from studio.files import MIB, file_size
from studio.frf import frf_of_model
from studio.identify import (
    IdentificationError,
    IdentifiedModel,
    Validation,
    check_model,
    identify,
    validate,
)
from studio.io.signals import read_signal_file
from studio.problem import MAX_STATES

__all__ = [
    "RECORD_MIN_SAMPLES",
    "read_record",
    "identify_record",
    "save_model",
    "load_model",
    "plant_fragment",
    "write_identification",
    "identification_text",
]

#: Shortest record accepted by :func:`read_record` (samples).
RECORD_MIN_SAMPLES = 200


def _read_record(path: str | Path, *, inputs: Sequence[str], outputs: Sequence[str], ts: float | None,
                 rtol: float, units: Mapping[str, str] | None,
                 resample: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, tuple[str, ...]]:
    """:func:`read_record` and the notes of the reader (units converted, columns ignored, resampled)."""
    inputs, outputs = list(inputs), list(outputs)
    if not inputs or not outputs:
        raise TargetError(f"name at least one input and one output column of {Path(path).name}; got inputs "
                          f"{inputs}, outputs {outputs}")
    want = [(units or {}).get(c) for c in inputs + outputs]
    sig = read_signal_file(path, inputs + outputs, ts=ts, rtol=rtol, units=want, resample=resample,
                           min_rows=RECORD_MIN_SAMPLES)
    t, X, ts = sig.t, sig.values, sig.ts
    return t, X[:, : len(inputs)], X[:, len(inputs) :], ts, tuple(sig.notes)


def read_record(path: str | Path, *, inputs: Sequence[str], outputs: Sequence[str], ts: float | None = None,
                rtol: float = 1e-6, units: Mapping[str, str] | None = None,
                resample: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Read an identification record: CSV with a header, first column ``t`` (s), then named columns
    (:func:`studio.io.csv.read_csv_signals`: comment lines allowed, line numbers in every error), or an
    RPC III file with channels of those names (:func:`studio.io.rpc3.read_rpc3`).

    Parameters
    ----------
    path : path-like
    inputs, outputs : sequence of str
        Column names of the drive channels and of the measured responses.
    ts : float, optional
        Expected sampling time; default: read from the ``t`` column.
    rtol : float
        Relative tolerance of the sampling-time check.
    units : mapping of column name to unit, optional
        The unit each signal is expected in (the plant's): a unit in the file's header (``x_0 [mm]``) is
        converted to it or refused when of another kind; columns not named here are converted to SI.
    resample : bool
        With ``ts``: a record uniformly sampled at another step is resampled to ``ts``
        (:func:`studio.io.csv.resample_uniform`) instead of refused.

    Returns
    -------
    (t, u, y, ts) : (N,), (N, m), (N, p), float

    Raises
    ------
    TargetError
        No input or no output named, and every error of :func:`~studio.io.csv.read_csv_signals` (missing
        file, header or column; non-numeric or NaN values; non-uniform sampling or, without ``resample``,
        a sampling time different from ``ts``), with at least :data:`RECORD_MIN_SAMPLES` rows required.
    """
    t, u, y, ts, _ = _read_record(path, inputs=inputs, outputs=outputs, ts=ts, rtol=rtol, units=units,
                                  resample=resample)
    return t, u, y, ts


def identify_record(
    record: str | Path,
    *,
    inputs: Sequence[str],
    outputs: Sequence[str],
    ts: float | None = None,
    validation: str | Path | None = None,
    validation_fraction: float = 0.25,
    order: int | None = None,
    horizon: int | None = None,
    method: str = "moesp",
    feedthrough: str = "auto",
    gap: float = 3.0,
    remove_means: bool = False,
    blocking_zeros: Sequence[complex] = (),
    units: Mapping[str, str] | None = None,
    resample: bool = False,
    progress: Callable[[str], None] | None = None,
) -> tuple[IdentifiedModel, Validation]:
    """Identify from a CSV record and validate on a second record (or the held-out end of the first).

    Returns ``(model, validation)``: the :class:`IdentifiedModel` and its :class:`Validation`.
    ``validation`` is a second CSV with the same columns; without it the last ``validation_fraction``
    of the record is held out (and not used for identification). ``units``: the unit of each signal by
    name; ``resample``: a record of another step than ``ts`` is resampled to ``ts`` (:func:`read_record`).
    ``progress`` is told each note of the readers (units converted, columns ignored, resampled).
    """
    say = progress if progress is not None else (lambda text: None)
    _, u, y, ts, notes = _read_record(record, inputs=inputs, outputs=outputs, ts=ts, rtol=1e-6, units=units,
                                      resample=resample)
    for note in notes:
        say(note)
    if validation is not None:
        _, uv, yv, _, notes = _read_record(validation, inputs=inputs, outputs=outputs, ts=ts, rtol=1e-6,
                                           units=units, resample=resample)
        for note in notes:
            say(note)
    else:
        if not (0.0 < float(validation_fraction) < 1.0):
            raise IdentificationError(f"validation_fraction must be in (0, 1), got {validation_fraction}")
        k = int(round(u.shape[0] * (1.0 - float(validation_fraction))))
        u, uv, y, yv = u[:k], u[k:], y[:k], y[k:]
    model = identify(
        u, y, ts=ts, order=order, horizon=horizon, method=method, feedthrough=feedthrough, gap=gap,
        remove_means=remove_means, blocking_zeros=blocking_zeros, input_names=inputs, output_names=outputs,
    )
    return model, validate(model, uv, yv, remove_means=remove_means)


# --------------------------------------------------------------------------------------- persistence


def save_model(model: IdentifiedModel, path: str | Path) -> None:
    """Write ``path`` (.npz) with arrays A, B, C, D, Ts (and the order decision for provenance)."""
    np.savez(
        path,
        A=model.A,
        B=model.B,
        C=model.C,
        D=model.D,
        Ts=np.float64(model.ts),
        singular_values=model.singular_values,
        d_ratio=model.d_ratio,
        fit_vaf=model.fit_vaf,
        x0=model.x0,
        input_names=np.array(model.input_names),
        output_names=np.array(model.output_names),
        method=np.array(model.method),
        order_selected=np.array(model.order_selected),
        feedthrough=np.array(model.feedthrough),
        horizon=np.int64(model.horizon),
        blocking_zeros=np.array(model.blocking_zeros, dtype=complex),
    )


#: largest model file read (A, B, C, D of MAX_STATES states take about 1 MiB)
MAX_MODEL_BYTES = 64 * MIB


def load_model(path: str | Path) -> IdentifiedModel:
    """Read a model written by :func:`save_model` (a file with only A, B, C, D, Ts also loads)."""
    file_size(path, what="model file", error=TargetError, max_bytes=MAX_MODEL_BYTES,
              why=f"a model of at most {MAX_STATES} states is far smaller")
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise TargetError(f"cannot read model file {path}: {exc}; expected an .npz with A, B, C, D, Ts") from None
    with z:
        missing = [k for k in ("A", "B", "C", "D", "Ts") if k not in z.files]
        if missing:
            raise TargetError(f"model file {path} lacks {missing}; expected arrays A, B, C, D and Ts")
        A, B, C, D = (np.asarray(z[k], dtype=float) for k in "ABCD")
        A, B, C, D = check_model(A, B, C, D)
        get = lambda k, default: z[k] if k in z.files else default  # noqa: E731
        n, p = A.shape[0], C.shape[0]
        return IdentifiedModel(
            A=A,
            B=B,
            C=C,
            D=D,
            ts=float(z["Ts"]),
            order=n,
            order_selected=str(get("order_selected", "given")),
            singular_values=np.asarray(get("singular_values", np.zeros(0)), dtype=float),
            method=str(get("method", "moesp")),
            horizon=int(get("horizon", 0)),
            feedthrough=str(get("feedthrough", "zero" if not np.any(D) else "estimated")),
            d_ratio=np.asarray(get("d_ratio", np.zeros(p)), dtype=float),
            fit_vaf=np.asarray(get("fit_vaf", np.full(p, np.nan)), dtype=float),
            x0=np.asarray(get("x0", np.zeros(n)), dtype=float),
            input_names=tuple(str(s) for s in get("input_names", [])),
            output_names=tuple(str(s) for s in get("output_names", [])),
            blocking_zeros=tuple(complex(v) for v in get("blocking_zeros", [])),
        )


def _toml_matrix(M):
    rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in np.atleast_2d(M))
    return "[" + rows + "]"


def plant_fragment(model: IdentifiedModel, *, record: str | None = None) -> str:
    """A TOML ``[plant]`` fragment holding the identified discrete-time model (numbers, SI units).

    ``[plant] discrete = {A, B, C, D}`` with ``Ts`` and the channel names; the identification summary
    goes into comments so that the fragment stays a valid table.
    """
    s = model.summary()
    lines = [
        "# identified discrete-time model x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k]",
        f"# method {s['method']}, order {s['order']} ({s['order_selected']}), horizon {s['horizon']}, "
        f"D {s['feedthrough']} (rms(D u)/rms(y) = {', '.join(f'{v:.2e}' for v in s['d_ratio'])})",
        f"# fit VAF on the identification record: {', '.join(f'{v:.3f}' for v in s['fit_vaf'])} %",
    ]
    if model.blocking_zeros:
        lines.append("# H(z) = 0 imposed at z = " + ", ".join(f"{z:.6g}" for z in model.blocking_zeros))
    if record is not None:
        lines.append(f"# from record {record}")
    lines += [
        "[plant]",
        f"ts = {model.ts!r}",
        "inputs = [" + ", ".join(f'"{n}"' for n in model.input_names) + "]",
        "outputs = [" + ", ".join(f'"{n}"' for n in model.output_names) + "]",
        "",
        "[plant.discrete]",
        f"A = {_toml_matrix(model.A)}",
        f"B = {_toml_matrix(model.B)}",
        f"C = {_toml_matrix(model.C)}",
        f"D = {_toml_matrix(model.D)}",
        "",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- studio identify


def write_identification(model: IdentifiedModel, val: Validation, out_dir: str | Path, *,
                         record: str | Path | None = None,
                         true_model: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
                         plot: Callable[..., None] | None = None, notes: Sequence[str] = ()) -> dict:
    """Write ``model.npz`` (A, B, C, D, Ts), ``plant.toml`` (fragment), ``validation.png`` and
    ``identification.json`` (order and D decisions, identification and validation VAF) into ``out_dir``.

    ``plot`` draws ``validation.png``: :func:`studio.figures.plot_validation`, passed in by the caller
    (``studio identify``, the report) because figures sit above files in the layer order; without it the
    folder has no figure and the JSON does not list one. ``true_model`` ``(A, B, C, D)``, when known,
    is drawn in the figure and its FRF error reported. ``notes``: what the readers did to the records
    (:func:`identify_record`'s ``progress``), kept as ``record_notes``. Returns the JSON content.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_model(model, out / "model.npz")
    (out / "plant.toml").write_text(plant_fragment(model, record=None if record is None else str(record)))
    figure = []
    if plot is not None:
        plot(val, out / "validation.png", true_model=true_model,
             title=f"identified model (order {model.order}, {model.method}) against the validation record")
        figure = ["validation.png"]
    H = val.H_model
    good = val.frf.coherence.min(axis=1) >= 0.9
    frf_err = float(np.abs(val.frf.H - H)[good].max() / np.abs(H).max()) if good.any() else float("nan")
    info = model.summary() | {
        "record": None if record is None else str(record),
        "record_notes": [str(n) for n in notes],
        "validation_vaf": [float(v) for v in val.vaf],
        "validation_frf_error": frf_err,
        "validation_frf_error_note": "max |H1(record) - H(model)| / max |H(model)| over bins with coherence >= 0.9",
        "files": ["model.npz", "plant.toml", *figure, "identification.json"],
    }
    if true_model is not None:
        Ht = frf_of_model(*true_model, ts=model.ts, freqs=val.freqs_fine)
        info["frf_error_vs_true"] = (np.abs(val.H_fine - Ht).max(axis=(0, 2)) / np.abs(Ht).max(axis=(0, 2))).tolist()
        info["frf_error_vs_true_note"] = "per output: max |H_model - H_true| / max |H_true| on the figure's grid"
    (out / "identification.json").write_text(json.dumps(info, indent=2))
    return info


def identification_text(info: dict) -> str:
    """A short printed summary of :func:`write_identification`'s JSON."""
    outs = info["outputs"]
    sv = ", ".join(f"{v:.3g}" for v in info["singular_values"][: info["order"] + 3])
    lines = [
        f"identified order {info['order']} ({'gap rule' if info['order_selected'] == 'gap' else 'given'}; "
        f"singular values {sv}, ...), method {info['method']}, {info['horizon']} block rows",
        f"D: {info['feedthrough']} (rms(D u)/rms(y) = {', '.join(f'{v:.2e}' for v in info['d_ratio'])}); "
        f"spectral radius {info['spectral_radius']:.6f}",
        f"{'output':24s}{'fit VAF %':>14s}{'validation VAF %':>20s}",
    ]
    for i, o in enumerate(outs):
        lines.append(f"{o:24s}{info['fit_vaf'][i]:14.3f}{info['validation_vaf'][i]:20.3f}")
    lines.append(f"FRF: max |H1 - H_model| / max |H_model| = {info['validation_frf_error']:.3g} (coherence >= 0.9)")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------ problems
