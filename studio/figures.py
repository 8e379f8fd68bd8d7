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
           "plot_error_psd", "plot_baseline", "plot_box", "box_marks", "box_data", "psd_ratio_words", "LOSS_WORDS",
           "plot_sweep", "plot_validation", "validation_labels"]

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


#: panels per row of the figures with one panel per output: rows as needed, each panel :data:`PANEL_SIZE`
#: inches, so a figure is at most ~1290 px wide (the report page shows it at up to ~1150 px) for any number
#: of outputs, and its panels keep their size
GRID_COLUMNS = 3
PANEL_SIZE = (3.4, 2.6)


def _panel_grid(n, *, title="", fontsize=8.5, bottom=0.55, left=0.8, right=0.2, gap_w=0.85, gap_h=0.8):
    """A figure of ``n`` equal panels in rows of at most :data:`GRID_COLUMNS`, fixed margins and gaps in
    inches (as :func:`_figure`: no layout engine) and ``title`` wrapped to the figure's width above them;
    returns ``(fig, axes)``, the ``n`` axes in reading order (the unused cells of the last row stay empty)."""
    import textwrap

    cols = max(1, min(GRID_COLUMNS, n))
    rows = -(-n // cols)
    pw, ph = PANEL_SIZE
    w = left + right + cols * pw + (cols - 1) * gap_w
    per_line = max(20, int(w * 72 / (0.6 * fontsize)))  # characters of a line at this font size
    lines = [x for part in title.split("\n") for x in (textwrap.wrap(part, per_line) or [""])] if title else []
    top = 0.3 + 1.45 * fontsize / 72 * len(lines)
    ph = max(ph, (w / 3 - top - bottom - (rows - 1) * gap_h) / rows)  # one row of three: taller, not a strip
    h = top + bottom + rows * ph + (rows - 1) * gap_h
    fig = _figure(w, h, left=left, right=right, bottom=bottom, top=top, wspace=gap_w / pw, hspace=gap_h / ph)
    grid = fig.add_gridspec(rows, cols)
    axes = [fig.add_subplot(grid[i // cols, i % cols]) for i in range(n)]
    if lines:
        fig.suptitle("\n".join(lines), fontsize=fontsize, y=1 - 0.12 / h, va="top")
    return fig, axes


def _edge_marks(ax, xs, texts, *, color="#b00"):
    """Points without a value (an unstable loop, a diverged run) drawn as such: a marker on the top edge of the
    axes at each ``x`` (data coordinates) with its words, outside the data's scale (no fake value)."""
    tr = ax.get_xaxis_transform()  # x in data, y in axes fraction
    for x, text in zip(xs, texts):
        ax.plot([x], [1.0], marker="v", color=color, ms=7, transform=tr, clip_on=False, zorder=5)
        ax.text(x, 0.97, text, transform=tr, ha="center", va="top", fontsize=6.5, color=color, zorder=5)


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
    fig = _figure(12, max(2.8 * p + 0.6, 4.4))  # at most 12 : 4.4 for one output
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
    fig = _figure(12, max(2.6 * p + 0.6, 4.2))  # at most 12 : 4.2 for one output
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


#: what ``100 - VAF`` is relative to, on the figures' axes (VAF = (1 - var(y - r)/var(y)) x 100, the paper's)
LOSS_WORDS = "100 - VAF = 100 var(y-r)/var(y)"


def psd_ratio_words(band: tuple[float, float]) -> str:
    """What :func:`studio.comfort.error_psd`'s ``psd_error_db`` is, for legends and column notes."""
    return (f"error vs target in {band[0]:g}-{band[1]:g} Hz: 10 log10 of the error's band power (PSD of y - r "
            f"integrated over the band) over the target's; 0 dB = an error as large as the target, -20 dB = a tenth "
            f"of its RMS; lower is better")


def plot_error_psd(r: np.ndarray, ys: Mapping[str, np.ndarray], ts: float, *, names: Sequence[str],
                   units: Sequence[str], band: tuple[float, float], path: str | Path) -> bytes:
    """Error PSD of each run (kind -> response (N, p)) against the target's PSD, one panel per output in rows of
    at most :data:`GRID_COLUMNS`, evaluation band shaded, each law's error/target band power in dB in the panel."""
    from .comfort import error_psd

    p = r.shape[1]
    lo, hi = (band if band is not None else error_psd(r, r, ts)["band"])
    fig, axes = _panel_grid(p, title=f"error PSD of each law (PSD of y - r, solid) vs the target's PSD (dashed); "
                                     f"shaded: evaluation band {lo:g}-{hi:g} Hz\ndB in each panel: 10 log10 of the "
                                     f"error's band power over the target's (0 dB = as large as the target; lower "
                                     f"is better)")
    ratios = {}
    for kind, y in ys.items():
        spec = error_psd(y, r, ts, band=band)
        ratios[kind] = spec["psd_error_db"]
        for j in range(p):
            axes[j].loglog(spec["freqs"][1:], spec["P_error"][1:, j], lw=0.8, label=LABELS.get(kind, kind))
    spec = error_psd(r, r, ts, band=band)
    for j, name in enumerate(names):
        ax = axes[j]
        ax.loglog(spec["freqs"][1:], spec["P_target"][1:, j], "k--", lw=0.8, label="target r")
        ax.axvspan(*spec["band"], color="0.9", zorder=0)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("frequency [Hz]", fontsize=8)
        ax.set_ylabel(f"PSD [{_psd_unit(_unit_of(units, j))}]", fontsize=8)
        ax.tick_params(labelsize=7, which="both")
        words = "\n".join(f"{kind}: {v[j]:.1f} dB" for kind, v in ratios.items())
        if words:
            ax.text(0.02, 0.03, "error/target in band\n" + words, transform=ax.transAxes, fontsize=6,
                    va="bottom", ha="left", bbox=dict(fc="white", ec="0.8", alpha=0.85, pad=2))
    axes[0].legend(fontsize=6, loc="upper right")
    return _save(fig, path)


def plot_baseline(vaf_history: np.ndarray, single: Mapping[str, Sequence[float]], *, names: Sequence[str],
                  title: str, path: str | Path) -> bytes:
    """``100 - VAF`` after each drive-file iteration, beside each controller's single run (dashed), one panel
    per output in rows of at most :data:`GRID_COLUMNS`."""
    from matplotlib.ticker import MaxNLocator

    vaf_history = np.asarray(vaf_history)
    p = vaf_history.shape[1]
    fig, axes = _panel_grid(p, title=title)
    its = np.arange(vaf_history.shape[0])
    for j, name in enumerate(names):
        ax = axes[j]
        ax.semilogy(its, np.maximum(100.0 - vaf_history[:, j], 1e-8), "ko-", ms=3, label="drive-file iteration")
        for kind, vaf in single.items():
            if kind == "ff" or not np.isfinite(vaf[j]):
                continue
            ax.axhline(max(100.0 - vaf[j], 1e-8), lw=1, ls="--", color=f"C{list(LABELS).index(kind) % 10}",
                       label=f"{LABELS.get(kind, kind)} (1 run)")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("iteration (0 = initial drive H+ r)", fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel(f"{LOSS_WORDS} [%]", fontsize=7)
        ax.tick_params(labelsize=7, which="both")
        ax.grid(True, which="both", lw=0.3)
    axes[0].legend(fontsize=6)
    return _save(fig, path)


def box_labels(ver: BoxVerification) -> list[str]:
    """The x tick labels of :func:`plot_box`: the law's name, and under it "UNSTABLE at n/S" where its loop
    grows at n of the S points of the box (those points have no VAF in the VAF panels)."""
    out = []
    for k in ver.metrics:
        n = int(np.count_nonzero(ver.unstable(k)))
        out.append(k + (f"\nUNSTABLE\nat {n}/{len(ver.points)}" if n else ""))
    return out


def box_marks(ver: BoxVerification, j: int) -> list[tuple[int, str]]:
    """The points of :func:`plot_box`'s panel of output ``j`` that have no VAF, per law (1-based box position):
    ``(position, "n UNSTABLE")`` where the loop grows at n points and ``(position, "n diverged")`` where a stable
    loop's run did not stay finite (rig effects); drawn as markers on the panel's top edge, never as a value."""
    out = []
    for i, k in enumerate(ver.metrics, start=1):
        bad = np.asarray(ver.unstable(k), dtype=bool)
        div = int(np.count_nonzero(~np.isfinite(np.asarray(ver.metrics[k].vaf)[~bad, j])))
        words = ([f"{int(bad.sum())} UNSTABLE"] if bad.any() else []) + ([f"{div} diverged"] if div else [])
        if words:
            out.append((i, "\n".join(words)))
    return out


def box_data(ver: BoxVerification, j: int) -> list[np.ndarray]:
    """The values :func:`plot_box` draws for output ``j``, per law: ``100 - VAF`` (%) at the points where the
    loop is stable and the run finite, nothing else (``[nan]``, no box, where no point has a VAF)."""
    out = []
    for k in ver.metrics:
        v = np.asarray(ver.metrics[k].vaf)[~np.asarray(ver.unstable(k), dtype=bool), j]
        v = v[np.isfinite(v)]
        out.append(np.maximum(100.0 - v, 1e-8) if v.size else np.array([np.nan]))
    return out


def plot_box(ver: BoxVerification, path: str | Path) -> bytes:
    """Box plots over the points of the verification, one panel per output in rows of at most
    :data:`GRID_COLUMNS`: ``100 - VAF`` over the points where the loop is stable and the run finite (the points
    without a VAF, unstable or diverged, are counted in a marker on the top edge: :func:`box_marks`), and the
    closed-loop spectral radius (last panel)."""
    kinds = list(ver.metrics)
    ticks = box_labels(ver)
    p = len(ver.output_names)
    S = len(ver.points)
    fig, axes = _panel_grid(p + 1, title=f"over the {S} points of the parameter box: {LOSS_WORDS} (box: quartiles, "
                                         f"whiskers: min-max) of the points with a VAF; a marker on the top edge "
                                         f"counts the points without one (loop UNSTABLE, or run diverged)")
    for j, name in enumerate(ver.output_names):
        ax = axes[j]
        ax.boxplot(box_data(ver, j), whis=(0, 100))
        ax.set_yscale("log")
        ax.set_xticks(range(1, len(kinds) + 1), ticks, fontsize=6.5)
        ax.set_ylabel(f"{LOSS_WORDS} [%]", fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.tick_params(axis="y", labelsize=7, which="both")
        marks = box_marks(ver, j)
        _edge_marks(ax, [m[0] for m in marks], [m[1] for m in marks])
    ax = axes[p]
    ax.boxplot([ver.spectral_radius[k] for k in kinds], whis=(0, 100))
    ax.axhline(1.0, color="r", lw=0.8)
    ax.set_xticks(range(1, len(kinds) + 1), ticks, fontsize=6.5)
    ax.set_title("closed-loop spectral radius (red: 1, the stability limit)", fontsize=8)
    ax.set_ylabel("spectral radius [-]", fontsize=7)
    ax.tick_params(axis="y", labelsize=7)
    return _save(fig, path)


def plot_sweep(rows: Sequence[Mapping], path: str | Path, *, outputs: Sequence[str]) -> Path:
    """Worst VAF per output (over targets and points) for every design and controller of a sweep: bars of
    ``100 - VAF`` on a log axis, one panel per output in rows of at most :data:`GRID_COLUMNS`; a design and
    law unstable (VAF None) or diverged somewhere has no bar but a marker on the panel's top edge."""
    designs = sorted({(r["design_id"], r["radius"], r["phi"]) for r in rows}, key=lambda t: t[0])
    kinds = list(dict.fromkeys(r["kind"] for r in rows))
    fig, axes = _panel_grid(len(outputs), title=f"worst over targets and box points: {LOSS_WORDS}; a marker on "
                                                f"the top edge: unstable or diverged somewhere (no VAF)")
    width = 0.8 / max(1, len(kinds))

    def design_name(d):
        radius = "problem file's" if d[1] is None else f"{d[1]:g}"
        phi = "problem file's" if d[2] is None else f"{d[2]:g}"
        return f"surface radius {radius}\nPhi {phi}"

    for j, o in enumerate(outputs):
        ax = axes[j]
        for k, kind in enumerate(kinds):
            worst = []
            for d in designs:
                vals = [-np.inf if r[f"vaf_{o}"] is None else r[f"vaf_{o}"]  # None: unstable at that point
                        for r in rows if r["design_id"] == d[0] and r["kind"] == kind]
                worst.append(min(vals) if vals else np.nan)
            worst = np.array(worst, dtype=float)
            bad = np.isneginf(worst) | np.isposinf(worst)
            loss = np.where(np.isfinite(worst), np.maximum(100.0 - worst, 1e-8), np.nan)
            x = np.arange(len(designs)) + k * width
            ax.bar(x, loss, width=width, label=LABELS.get(kind, kind), color=f"C{k}")
            _edge_marks(ax, x[bad], ["no VAF"] * int(bad.sum()), color=f"C{k}")
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(designs)) + 0.4 - width / 2, [design_name(d) for d in designs], fontsize=6.5)
        ax.set_ylabel(f"{LOSS_WORDS} [%]", fontsize=7)
        ax.set_title(o, fontsize=9)
    axes[0].legend(fontsize=6)
    path = Path(path)
    _save(fig, path)
    return path


def _ratio_unit(uo: str, ui: str) -> str:
    """The unit of an FRF from input unit ``ui`` to output unit ``uo`` (``(m/s^2)/m``)."""
    def wrap(u):
        return f"({u})" if "/" in u or " " in u else u
    return f"{wrap(uo)}/{wrap(ui)}"


def validation_labels(validation: Validation, output_units: Sequence[str] = (),
                      input_units: Sequence[str] = ()) -> tuple[list[list[str]], list[str]]:
    """The axis labels of :func:`plot_validation`: ``(frf, time)`` with ``frf[i][j]`` the |H| label of output i
    and input j (``"|H| [(m/s^2)/m]"``, or "in the record's units, y/u" where a unit is not known: never a bare
    ``-``) and ``time[i]`` the signal label of output i (its unit, or "record's unit")."""
    p, m = len(validation.output_names), len(validation.input_names)
    frf = [[(f"|H| [{_ratio_unit(_unit_of(output_units, i), _unit_of(input_units, j))}]"
             if _unit_of(output_units, i) and _unit_of(input_units, j) else
             "|H| [record's unit of y / of u]") for j in range(m)] for i in range(p)]
    time = [signal_label(validation.output_names[i], _unit_of(output_units, i) or "record's unit") for i in range(p)]
    return frf, time


def plot_validation(validation: Validation, path: str | Path, *,
                    true_model: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
                    title: str | None = None, max_seconds: float = 10.0,
                    output_units: Sequence[str] = (), input_units: Sequence[str] = ()) -> None:
    """Write a PNG: per output and input the FRF magnitude (H1 of the validation record, identified model,
    optionally the true model ``(A, B, C, D)``) with the coherence, and per output a free-run window
    (measured, model, error), every axis in the signals' units (:func:`validation_labels`). Uses the Agg
    canvas directly (no global backend change) and fixed margins (:func:`_figure`)."""
    est = validation.frf
    p, m = validation.H_model.shape[1], validation.H_model.shape[2]
    ff = validation.freqs_fine
    H_true = None
    if true_model is not None:
        H_true = frf_of_model(*true_model, ts=validation.ts, freqs=ff)
    frf_labels, time_labels = validation_labels(validation, output_units, input_units)
    pw, ph, gap_w, gap_h, left, right, top, bottom = 3.3, 2.3, 1.3, 0.75, 0.8, 0.3, 0.45 if title else 0.3, 0.5
    w = left + right + (m + 1) * pw + m * gap_w
    ph = max(ph, (w / 3 - top - bottom - (p - 1) * gap_h) / p)  # taller panels, not a strip, for many inputs
    h = top + bottom + p * ph + (p - 1) * gap_h
    fig = _figure(w, h, left=left, right=right, top=top, bottom=bottom, wspace=gap_w / pw, hspace=gap_h / ph)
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
            ax2.set_ylabel("coherence [-]", fontsize=7, color="C2")
            ax2.tick_params(labelsize=6)
            ax.set_title(f"|H| {validation.output_names[i]} / {validation.input_names[j]}", fontsize=8)
            ax.set_ylabel(frf_labels[i][j], fontsize=7)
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
        ax.set_ylabel(time_labels[i], fontsize=7)
        ax.set_xlabel("time [s]", fontsize=7)
        ax.tick_params(labelsize=6)
        if i == 0:
            ax.legend(fontsize=6, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=9, y=1 - 0.08 / h, va="top")
    _save(fig, path, dpi=110)
