"""Figures of finished results (report layer): drawn from stage outputs, computing nothing new.

Each function writes one PNG through the Agg canvas directly (no global matplotlib backend change, so
importing this module in a notebook or a server leaves the user's backend alone).

* :func:`plot_validation` -- an identified model against its validation record (:class:`studio.identify.Validation`).
"""

from __future__ import annotations

import numpy as np

from studio.frf import frf_of_model
from studio.identify import Validation

__all__ = ["plot_validation"]


def plot_validation(validation: Validation, path, *, true_model=None, title=None, max_seconds=10.0) -> None:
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
        ax.set_xlabel("time [s]", fontsize=7)
        ax.tick_params(labelsize=6)
        if i == 0:
            ax.legend(fontsize=6, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=110)
