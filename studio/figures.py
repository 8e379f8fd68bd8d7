"""Figures of finished results (report layer): drawn from stage outputs, computing nothing new.

Each function writes one PNG through the Agg canvas directly (no global matplotlib backend change, so
importing this module in a notebook or a server leaves the user's backend alone) and returns its bytes.
Every axis carries a label with its unit where the unit is known (the plant's declared output and input
units; :func:`signal_label`).

* :func:`plot_tracking` -- target vs response and error per output for one controller (the paper's Figs 3-6);
* :func:`plot_target` -- the target and its PSD;  :func:`plot_error_psd` -- error spectra of every run;
* :func:`plot_baseline` -- the drive-file iteration against each controller's single run;
* :func:`plot_box` -- VAF loss and spectral radius over the points of the parameter box;
* :func:`plot_sweep` -- worst VAF loss per design and controller of a sweep;
* :func:`plot_validation` -- an identified model against its validation record (:class:`studio.identify.Validation`).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from studio.frf import frf_of_model
from studio.identify import Validation

if TYPE_CHECKING:
    from studio.verify import BoxVerification

__all__ = ["LABELS", "signal_label", "tracking_titles", "plot_tracking", "box_labels", "plot_target",
           "plot_error_psd", "plot_baseline", "plot_box",
           "plot_sweep", "plot_validation"]

#: the controllers' names in figures, tables and printed output
LABELS = {
    "ff": "feed-forward only",
    "smc": "direct linear SMC (19)",
    "smc_de": "SMC + disturbance estimator (22)",
    "smc_seo": "SMC + state-error observer (23)-(24)",
}


def signal_label(name: str, unit: str | None) -> str:
    """``"name [unit]"`` (``"name"`` when the unit is unknown)."""
    return f"{name} [{unit}]" if unit else name


def _unit_of(units: Sequence[str], j: int) -> str:
    return units[j] if j < len(units) else ""


def _psd_unit(unit: str) -> str:
    return f"({unit})²/Hz" if unit else "1/Hz"


def _figure(w, h, *, left=0.85, right=0.25, bottom=0.55, top=0.5, wspace=0.28, hspace=0.32):
    """A figure of ``w`` x ``h`` inches with fixed margins (inches around the axes grid; ``wspace``/``hspace``
    as fractions of an axes): the layout engines measure every tick label and take longer than the drawing."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h, wspace=wspace,
                        hspace=hspace)
    return fig


def _save(fig, path, dpi=100) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    data = buf.getvalue()
    Path(path).write_bytes(data)
    return data


def tracking_titles(vaf: Sequence[float | None] | None, unstable: str | None = None) -> list[str]:
    """The error panels' titles of :func:`plot_tracking`: ``"VAF 99.993 %"`` per output, or the ``unstable``
    words (``studio.verify.unstable_words``, e.g. "UNSTABLE (spectral radius 1.00095)") for every output of a
    loop that grows: no VAF is shown for it."""
    if unstable is not None:
        return [f"{unstable}: no VAF" for _ in vaf]
    return [f"VAF {v:.3f} %" for v in vaf]


def plot_tracking(t: np.ndarray, r: np.ndarray, y: np.ndarray, *, names: Sequence[str], units: Sequence[str],
                  title: str, vaf: Sequence[float | None] | None, path: str | Path,
                  unstable: str | None = None) -> bytes:
    """Target ``r`` vs response ``y`` (N, p) and the error per output, with the VAF per output (or, for an
    unstable loop, ``unstable`` in every title and the response drawn up to where it stays finite)."""
    p = r.shape[1]
    fig = _figure(12, 2.8 * p + 0.6)
    axes = fig.subplots(p, 2, squeeze=False, sharex=True)
    heads = tracking_titles(vaf, unstable)
    y = np.asarray(y, dtype=float)
    with np.errstate(invalid="ignore"):
        finite = (np.abs(y) < 1e100).all(axis=1)  # NaN compares False
    if not finite.all():  # an unstable run that overflowed: draw it up to its last finite sample
        n = int(np.argmin(finite))
        t, r, y = t[:n], r[:n], y[:n]
    if unstable is not None:
        title = f"{title}: {unstable}"
    for j, name in enumerate(names):
        lab = signal_label(name, _unit_of(units, j))
        ax = axes[j, 0]
        ax.plot(t, r[:, j], "k", lw=0.8, label="target r")
        ax.plot(t, y[:, j], "C1", lw=0.6, label="response y")
        ax.set_ylabel(lab, fontsize=8)
        ax.legend(loc="upper right", fontsize=8)
        ax2 = axes[j, 1]
        ax2.plot(t, y[:, j] - r[:, j], "C3", lw=0.6)
        ax2.set_ylabel(signal_label(f"error y - r, {name}", _unit_of(units, j)), fontsize=8)
        ax2.set_title(heads[j], fontsize=9, color="#b00" if unstable is not None else "black")
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(title)
    return _save(fig, path, dpi=110)


def plot_target(t: np.ndarray, r: np.ndarray, ts: float, *, names: Sequence[str], units: Sequence[str],
                path: str | Path) -> bytes:
    """The target per output in time and its Welch PSD."""
    from .comfort import welch_psd

    p = r.shape[1]
    fig = _figure(12, 2.6 * p + 0.6)
    axes = fig.subplots(p, 2, squeeze=False)
    f, P = welch_psd(r, ts)
    for j, name in enumerate(names):
        u = _unit_of(units, j)
        axes[j, 0].plot(t, r[:, j], "k", lw=0.6)
        axes[j, 0].set_ylabel(signal_label(name, u), fontsize=8)
        axes[j, 1].loglog(f[1:], P[1:, j], "k", lw=0.8)
        axes[j, 1].set_ylabel(f"PSD of {name} [{_psd_unit(u)}]", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("frequency [Hz]")
    fig.suptitle("target r")
    return _save(fig, path)


def plot_error_psd(r: np.ndarray, ys: Mapping[str, np.ndarray], ts: float, *, names: Sequence[str],
                   units: Sequence[str], band: tuple[float, float], path: str | Path) -> bytes:
    """Error PSD of each run (kind -> response (N, p)) against the target's PSD, evaluation band shaded."""
    from .comfort import error_psd

    p = r.shape[1]
    fig = _figure(6 * p, 3.8)
    axes = fig.subplots(1, p, squeeze=False)
    for kind, y in ys.items():
        spec = error_psd(y, r, ts, band=band)
        for j in range(p):
            axes[0, j].loglog(spec["freqs"][1:], spec["P_error"][1:, j], lw=0.8, label=LABELS.get(kind, kind))
    spec = error_psd(r, r, ts, band=band)
    for j, name in enumerate(names):
        axes[0, j].loglog(spec["freqs"][1:], spec["P_target"][1:, j], "k--", lw=0.8, label="target")
        axes[0, j].axvspan(*spec["band"], color="0.9", zorder=0)
        axes[0, j].set_title(f"error PSD, {name} (evaluation band shaded)", fontsize=9)
        axes[0, j].set_xlabel("frequency [Hz]")
        axes[0, j].set_ylabel(f"PSD of y - r [{_psd_unit(_unit_of(units, j))}]", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    return _save(fig, path)


def plot_baseline(vaf_history: np.ndarray, single: Mapping[str, Sequence[float]], *, names: Sequence[str],
                  title: str, path: str | Path) -> bytes:
    """``100 - VAF`` after each drive-file iteration, beside each controller's single run (dashed)."""
    vaf_history = np.asarray(vaf_history)
    p = vaf_history.shape[1]
    fig = _figure(6 * p, 3.8)
    axes = fig.subplots(1, p, squeeze=False)
    its = np.arange(vaf_history.shape[0])
    for j, name in enumerate(names):
        ax = axes[0, j]
        ax.semilogy(its, np.maximum(100.0 - vaf_history[:, j], 1e-8), "ko-", ms=3, label="drive-file iteration")
        for kind, vaf in single.items():
            if kind == "ff" or not np.isfinite(vaf[j]):
                continue
            ax.axhline(max(100.0 - vaf[j], 1e-8), lw=1, ls="--", color=f"C{list(LABELS).index(kind) % 10}",
                       label=f"{LABELS.get(kind, kind)} (1 run)")
        ax.set_xlabel("iteration (0 = initial drive H+ r)")
        ax.set_ylabel(f"100 - VAF of {name} [%]", fontsize=8)
        ax.grid(True, which="both", lw=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def box_labels(ver: BoxVerification) -> list[str]:
    """The x tick labels of :func:`plot_box`: the law's name, and under it "UNSTABLE at n/S" where its loop
    grows at n of the S points of the box (those points have no VAF in the VAF panels)."""
    out = []
    for k in ver.metrics:
        n = int(np.count_nonzero(ver.unstable(k)))
        out.append(k + (f"\nUNSTABLE\nat {n}/{len(ver.points)}" if n else ""))
    return out


def plot_box(ver: BoxVerification, path: str | Path) -> bytes:
    """Box plots over the points of the verification: ``100 - VAF`` per output (over the points where the loop
    is stable; the laws unstable somewhere are marked so) and the spectral radius."""
    kinds = list(ver.metrics)
    ticks = box_labels(ver)
    p = len(ver.output_names)
    fig = _figure(5 * (p + 1), 4.0)
    axes = fig.subplots(1, p + 1, squeeze=False)
    for j, name in enumerate(ver.output_names):
        ax = axes[0, j]
        data = []
        for k in kinds:
            v = ver.metrics[k].vaf[~ver.unstable(k), j]
            v = np.maximum(100.0 - np.where(np.isfinite(v), v, -1e6), 1e-8)
            data.append(v if v.size else np.array([np.nan]))
        ax.boxplot(data, whis=(0, 100))
        ax.set_yscale("log")
        ax.set_xticks(range(1, len(kinds) + 1), ticks, fontsize=7)
        ax.set_ylabel(f"100 - VAF of {name} [%]", fontsize=8)
        ax.set_title(f"over the stable ones of {len(ver.points)} points of the box", fontsize=9)
    ax = axes[0, p]
    ax.boxplot([ver.spectral_radius[k] for k in kinds], whis=(0, 100))
    ax.axhline(1.0, color="r", lw=0.8)
    ax.set_xticks(range(1, len(kinds) + 1), ticks, fontsize=7)
    ax.set_ylabel("closed-loop spectral radius [-]", fontsize=8)
    return _save(fig, path)


def plot_sweep(rows: Sequence[Mapping], path: str | Path, *, outputs: Sequence[str]) -> Path:
    """Worst VAF per output (over targets and points) for every design and controller of a sweep: bars of
    ``100 - VAF`` on a log axis; loops unstable (VAF None) or diverged somewhere are drawn at the top and marked."""
    designs = sorted({(r["design_id"], r["radius"], r["phi"]) for r in rows}, key=lambda t: t[0])
    kinds = list(dict.fromkeys(r["kind"] for r in rows))
    fig = _figure(6 * len(outputs), 4.2)
    axes = fig.subplots(1, len(outputs), squeeze=False)
    width = 0.8 / max(1, len(kinds))

    def design_name(d):
        radius = "problem file's" if d[1] is None else f"{d[1]:g}"
        phi = "problem file's" if d[2] is None else f"{d[2]:g}"
        return f"surface radius {radius}\nPhi {phi}"

    for j, o in enumerate(outputs):
        ax = axes[0, j]
        for k, kind in enumerate(kinds):
            worst = []
            for d in designs:
                vals = [-np.inf if r[f"vaf_{o}"] is None else r[f"vaf_{o}"]  # None: unstable at that point
                        for r in rows if r["design_id"] == d[0] and r["kind"] == kind]
                worst.append(min(vals) if vals else np.nan)
            loss = np.array([1e3 if not np.isfinite(v) else max(100.0 - v, 1e-8) for v in worst])
            x = np.arange(len(designs)) + k * width
            ax.bar(x, loss, width=width, label=LABELS.get(kind, kind))
            for xi, v in zip(x, worst):
                if not np.isfinite(v):
                    ax.text(xi, 1e3, "x", ha="center", va="bottom", color="r")
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(designs)) + 0.4 - width / 2, [design_name(d) for d in designs], fontsize=8)
        ax.set_ylabel(f"100 - worst VAF of {o} [%]", fontsize=8)
        ax.set_title("worst over targets and box points (x: unstable or diverged)", fontsize=9)
    axes[0, 0].legend(fontsize=7)
    path = Path(path)
    _save(fig, path)
    return path


def plot_validation(validation: Validation, path: str | Path, *,
                    true_model: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
                    title: str | None = None, max_seconds: float = 10.0,
                    output_units: Sequence[str] = (), input_units: Sequence[str] = ()) -> None:
    """Write a PNG: per output and input the FRF magnitude (H1 of the validation record, identified model,
    optionally the true model ``(A, B, C, D)``) with the coherence, and per output a free-run window
    (measured, model, error). Uses the Agg canvas directly (no global backend change)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    est = validation.frf
    p, m = validation.H_model.shape[1], validation.H_model.shape[2]
    ff = validation.freqs_fine
    H_true = None
    if true_model is not None:
        H_true = frf_of_model(*true_model, ts=validation.ts, freqs=ff)
    fig = Figure(figsize=(4.4 * m + 4.4, 2.7 * p + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(p, m + 1)
    f = est.freqs[1:]
    for i in range(p):
        for j in range(m):
            ax = fig.add_subplot(grid[i, j])
            ax.loglog(f, np.abs(est.H[1:, i, j]), color="0.55", lw=1.0, label="H1 of the record")
            ax.loglog(ff, np.abs(validation.H_fine[:, i, j]), color="C0", lw=1.2, label="identified model")
            if H_true is not None:
                ax.loglog(ff, np.abs(H_true[:, i, j]), "--", color="C3", lw=1.0, label="true")
            ax2 = ax.twinx()
            ax2.semilogx(f, est.coherence[1:, i], color="C2", lw=0.6, alpha=0.6)
            ax2.set_ylim(0, 1.05)
            ax2.set_ylabel("coherence", fontsize=7, color="C2")
            ax2.tick_params(labelsize=6)
            ax.set_title(f"|H| {validation.output_names[i]} / {validation.input_names[j]}", fontsize=8)
            uo, ui = _unit_of(output_units, i), _unit_of(input_units, j)
            ax.set_ylabel(f"|H| [{uo or '-'}/{ui or '-'}]", fontsize=7)
            ax.set_xlabel("frequency [Hz]", fontsize=7)
            ax.tick_params(labelsize=6, which="both")
            if i == 0 and j == 0:
                ax.legend(fontsize=6, loc="lower left")
        ax = fig.add_subplot(grid[i, m])
        k = min(validation.y.shape[0], max(2, int(max_seconds / validation.ts)))
        t = np.arange(k) * validation.ts
        ax.plot(t, validation.y[:k, i], color="0.55", lw=0.8, label="measured")
        ax.plot(t, validation.yhat[:k, i], color="C0", lw=0.6, label="model (free run)")
        ax.plot(t, validation.y[:k, i] - validation.yhat[:k, i], color="C3", lw=0.6, label="error")
        ax.set_title(f"{validation.output_names[i]}: validation VAF {validation.vaf[i]:.3f} %", fontsize=8)
        ax.set_ylabel(signal_label(validation.output_names[i], _unit_of(output_units, i)), fontsize=7)
        ax.set_xlabel("time [s]", fontsize=7)
        ax.tick_params(labelsize=6)
        if i == 0:
            ax.legend(fontsize=6, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=110)
