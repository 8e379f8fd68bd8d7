"""Stage *report* (verifier page): one self-contained ``report.html`` an engineer can hand on.

The page holds, with every figure embedded as base64 PNG (each figure is also written as a PNG file):
the problem (plant, parameters, box, target), the design (surface, reaching law, observer, invariant
zeros), the certificate summary when ``DIR/certificate.json`` exists, the VAF table next to the
paper's, comfort and spectral metrics on the system, the industrial drive-file iteration baseline
against each controller's single run, and the worst case and distribution over the parameter box.

Numbers come from :func:`studio.verify.verify_results`, :func:`studio.twr.baseline_for_results` and
:func:`studio.comfort.tracking_metrics`; this module only formats them.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

__all__ = ["write_report", "comfort_on_system", "render_page"]

_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1180px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;border-bottom:2px solid #444}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #bbb}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f0f0f0}td.l,th.l{text-align:left}img{max-width:100%;border:1px solid #ddd;margin:.4em 0}
.note{color:#555;font-size:.9em}.bad{color:#b00;font-weight:bold}.good{color:#070}
code{background:#f4f4f4;padding:0 3px}.scroll{overflow-x:auto}details{margin:.5em 0}
"""

_LABELS = {
    "ff": "feed-forward only",
    "smc": "direct linear SMC (19)",
    "smc_de": "SMC + disturbance estimator (22)",
    "smc_seo": "SMC + state-error observer (23)-(24)",
}


def _fmt(x):
    if x is None:
        return "&ndash;"
    if isinstance(x, str):
        return html.escape(x)
    x = float(x)
    if np.isnan(x):
        return "&ndash;"
    if np.isinf(x):
        return "diverged" if x < 0 else "&infin;"
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e6):
        return f"{x:.3e}"
    return f"{x:.7g}"


def _table(header, rows, *, left=1):
    h = "".join(f"<th class='l'>{html.escape(c)}</th>" if i < left else f"<th>{html.escape(c)}</th>"
                for i, c in enumerate(header))
    body = []
    for row in rows:
        cells = []
        for i, c in enumerate(row):
            raw = isinstance(c, str) and (c.startswith("<") or c.startswith("&"))
            txt = c if raw else (html.escape(c) if isinstance(c, str) else _fmt(c))
            cells.append(f"<td class='l'>{txt}</td>" if i < left else f"<td>{txt}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<div class='scroll'><table><tr>{h}</tr>{''.join(body)}</table></div>"


def _png(fig, path) -> str:
    """Save ``fig`` to ``path`` and return it base64-encoded."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    data = buf.getvalue()
    Path(path).write_bytes(data)
    return base64.b64encode(data).decode("ascii")


def _img(b64, alt) -> str:
    return f"<img alt='{html.escape(alt)}' src='data:image/png;base64,{b64}'>"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def comfort_on_system(res, *, band=None) -> dict:
    """:class:`studio.comfort.TrackingMetrics` of each single run on the system (kind -> metrics)."""
    from .comfort import tracking_metrics

    wk = [i for i, nm in enumerate(res.problem.outputs) if "acceleration" in nm]
    r = np.asarray(res.target.r)
    return {k: tracking_metrics(np.asarray(s.y), r, np.asarray(s.u), res.problem.ts, band=band, wk_channels=wk)
            for k, s in res.simulations.items()}


# ------------------------------------------------------------------------------------------------ figures
def _fig_target(res, out):
    from .comfort import welch_psd

    plt = _pyplot()
    t = np.asarray(res.target.t)
    r = np.asarray(res.target.r)
    p = r.shape[1]
    fig, axes = plt.subplots(p, 2, figsize=(12, 2.6 * p), squeeze=False)
    f, P = welch_psd(r, res.problem.ts)
    for j, name in enumerate(res.problem.outputs):
        axes[j, 0].plot(t, r[:, j], "k", lw=0.6)
        axes[j, 0].set_ylabel(name)
        axes[j, 1].loglog(f[1:], P[1:, j], "k", lw=0.8)
        axes[j, 1].set_ylabel(f"PSD {name}")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("f [Hz]")
    fig.suptitle("target r")
    fig.tight_layout()
    return _png(fig, out / "report_target.png")


def _fig_error_psd(res, out, band):
    from .comfort import error_psd

    plt = _pyplot()
    r = np.asarray(res.target.r)
    p = r.shape[1]
    fig, axes = plt.subplots(1, p, figsize=(6 * p, 3.6), squeeze=False)
    for kind, sim in res.simulations.items():
        spec = error_psd(np.asarray(sim.y), r, res.problem.ts, band=band)
        for j in range(p):
            axes[0, j].loglog(spec["freqs"][1:], spec["P_error"][1:, j], lw=0.8, label=_LABELS.get(kind, kind))
    spec = error_psd(r, r, res.problem.ts, band=band)
    for j, name in enumerate(res.problem.outputs):
        axes[0, j].loglog(spec["freqs"][1:], spec["P_target"][1:, j], "k--", lw=0.8, label="target")
        axes[0, j].axvspan(*spec["band"], color="0.9", zorder=0)
        axes[0, j].set_title(f"error PSD, {name} (evaluation band shaded)", fontsize=9)
        axes[0, j].set_xlabel("f [Hz]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return _png(fig, out / "report_error_psd.png")


def _fig_baseline(twr, res, out, single):
    plt = _pyplot()
    p = twr.vaf.shape[1]
    fig, axes = plt.subplots(1, p, figsize=(6 * p, 3.6), squeeze=False)
    its = np.arange(twr.vaf.shape[0])
    for j, name in enumerate(res.problem.outputs):
        ax = axes[0, j]
        loss = np.maximum(100.0 - twr.vaf[:, j], 1e-8)
        ax.semilogy(its, loss, "ko-", ms=3, label="drive-file iteration")
        for kind, vaf in single.items():
            if kind == "ff" or not np.isfinite(vaf[j]):
                continue
            ax.axhline(max(100.0 - vaf[j], 1e-8), lw=1, ls="--", color=f"C{list(_LABELS).index(kind) % 10}",
                       label=f"{_LABELS.get(kind, kind)} (1 run)")
        ax.set_xlabel("iteration (0 = initial drive H+ r)")
        ax.set_ylabel(f"100 - VAF [%], {name}")
        ax.grid(True, which="both", lw=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"drive-file iteration on the system (alpha = {twr.settings.alpha}, band "
                 f"{twr.band[0]:.2f}-{twr.band[1]:.1f} Hz, FRF {twr.frf_source}) vs one run of each controller",
                 fontsize=10)
    fig.tight_layout()
    return _png(fig, out / "report_baseline.png")


def _fig_box(ver, out):
    plt = _pyplot()
    kinds = list(ver.metrics)
    p = len(ver.output_names)
    fig, axes = plt.subplots(1, p + 1, figsize=(5 * (p + 1), 3.8), squeeze=False)
    for j, name in enumerate(ver.output_names):
        ax = axes[0, j]
        data = []
        for k in kinds:
            v = ver.metrics[k].vaf[:, j]
            data.append(np.maximum(100.0 - np.where(np.isfinite(v), v, -1e6), 1e-8))
        ax.boxplot(data, whis=(0, 100))
        ax.set_yscale("log")
        ax.set_xticks(range(1, len(kinds) + 1), kinds)
        ax.set_ylabel(f"100 - VAF [%], {name}")
        ax.set_title(f"over {len(ver.points)} points of the box", fontsize=9)
    ax = axes[0, p]
    ax.boxplot([ver.spectral_radius[k] for k in kinds], whis=(0, 100))
    ax.axhline(1.0, color="r", lw=0.8)
    ax.set_xticks(range(1, len(kinds) + 1), kinds)
    ax.set_ylabel("closed-loop spectral radius")
    fig.tight_layout()
    return _png(fig, out / "report_box.png")


# ------------------------------------------------------------------------------------------------ page
def render_page(title, sections) -> str:
    """A complete HTML document from ``[(heading, html_body), ...]``."""
    body = "".join(f"<h2>{html.escape(h)}</h2>{b}" for h, b in sections)
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>{body}</body></html>")


def _problem_section(res, fig_target):
    pr = res.problem
    units = dict(pr.section("parameters").get("units", {}))
    rows = []
    for k in pr.params_model:
        box = pr.box.get(k)
        rows.append([k, pr.params_model[k], pr.params_system[k], "fixed" if box is None else f"[{box[0]:g}, {box[1]:g}]",
                     units.get(k, "")])
    ti = res.target.info
    words = (f"ISO 8608 class {ti['road_class']} road at {ti['speed']} m/s, {ti['length']} s, seed {ti['seed']}, "
             f"driven through the system" if ti.get("source") == "iso8608" else f"target file {ti.get('file')}")
    return (f"<p>{html.escape(pr.description)}</p>"
            f"<p>Plant <code>{html.escape(res.symbolic.name)}</code>: states {', '.join(res.symbolic.state_names)}; "
            f"input {', '.join(res.symbolic.input_names)}; outputs {', '.join(pr.outputs)}; Ts = {pr.ts} s "
            f"(exact zero-order hold). Design on the <b>model</b>, verification on the <b>system</b> and over the box.</p>"
            + _table(["parameter", "model", "system", "box", "unit"], rows)
            + f"<p>Target: {html.escape(words)}; {ti.get('samples')} samples.</p>" + _img(fig_target, "target"))


def _design_section(res):
    d = res.design
    if d is None:
        return "<p>Feed-forward only (no feedback designed).</p>"
    s = d.surface
    L = next((c.L for c in d.controllers.values() if c.L is not None), None)
    z = lambda arr: ", ".join(f"{complex(v).real:.6g}" + (f"{complex(v).imag:+.3g}j" if abs(complex(v).imag) > 1e-12 else "")
                              for v in np.asarray(arr).ravel()) or "none"  # noqa: E731
    rows = [["S", np.array2string(np.asarray(s.S), precision=5)], ["M", np.array2string(np.asarray(s.M), precision=5)],
            ["Phi", np.array2string(np.asarray(d.Phi), precision=4)],
            ["L", np.array2string(np.asarray(L), precision=4) if L is not None else "none"],
            ["surface", f"{s.how}" + (f", radius {s.radius}" if s.radius is not None else "")],
            ["invariant zeros (fixed sliding modes)", z(s.fixed)], ["near-fixed sliding eigenvalues", z(s.near_fixed)],
            ["movable sliding eigenvalues", z(s.movable)]]
    ctrl_rows = [[_LABELS.get(k, k), c.Ak.shape[0], res.metrics[k]["spectral_radius"]] for k, c in d.controllers.items()]
    return (_table(["item", "value"], rows) + "<p>Controllers (each one discrete LTI system e_y &rarr; u_fb):</p>"
            + _table(["controller", "order", "spectral radius on the system"], ctrl_rows))


def _certificate_section(out):
    path = Path(out) / "certificate.json"
    if not path.exists():
        return None
    try:
        cert = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return f"<p class='bad'>certificate.json could not be read: {html.escape(str(exc))}</p>"
    rows = []
    for kind, c in dict(cert.get("controllers", {})).items():
        rows.append([_LABELS.get(kind, kind), str(c.get("method", "")), "yes" if c.get("strict") else "no",
                     c.get("rate"), c.get("complement_rate"), c.get("gamma"),
                     "yes" if c.get("unit_circle_mode") else "no", str(c.get("why_no_rate") or "")[:220]])
    return (f"<p>From <code>certificate.json</code> (format {html.escape(str(cert.get('format')))}, digest "
            f"<code>{html.escape(str(cert.get('digest', ''))[:16])}</code>&hellip;; re-check with "
            f"<code>studio check certificate.json</code>).</p>"
            + _table(["controller", "method", "strict", "certified rate", "rate off z=1", "parameter margin gamma",
                      "z = 1 mode", "note"], rows))


def _tracking_figures(res, out):
    """The tracking figures of :func:`studio.report.plot_tracking` (paper Figs 3-6), when written."""
    parts = []
    for kind in res.simulations:
        fp = Path(out) / f"tracking_{kind}.png"
        if fp.exists():
            parts.append(_img(base64.b64encode(fp.read_bytes()).decode("ascii"), f"tracking {kind}"))
    if not parts:
        return ""
    return ("<details><summary>Target vs response and error, per controller (as the paper's Figs 3-6)</summary>"
            + "".join(parts) + "</details>")


def _vaf_section(res):
    from .pipeline import PAPER_VAF

    outs = list(res.problem.outputs)
    paper = len(outs) == 2
    head = ["controller"] + [f"VAF {o} [%]" for o in outs] + ([f"paper {o}" for o in outs] if paper else [])
    head += ["RMS error " + o for o in outs]
    rows = []
    for kind, met in res.metrics.items():
        row = [_LABELS.get(kind, kind)] + list(met["vaf"])
        if paper:
            row += list(PAPER_VAF.get(kind, (None, None)))
        row += list(met["rms_error"])
        rows.append(row)
    return (_table(head, rows) + "<p class='note'>Paper: measured road target (not available); here the target of "
            "the Problem section. VAF = (1 - var(y - r)/var(y)) x 100 (paper's definition).</p>")


def _comfort_section(res, comfort, fig_psd):
    outs = list(res.problem.outputs)
    head = (["controller"] + [f"rel. RMS err {o}" for o in outs] + [f"peak err {o}" for o in outs]
            + [f"band RMS err {o}" for o in outs] + [f"PSD err {o} [dB]" for o in outs]
            + [f"W_k a_w {o} [m/s&sup2;]" for o in outs if "acceleration" in o]
            + ["drive RMS", "drive peak", "stroke", "drive vel. peak"])
    wk = [i for i, o in enumerate(outs) if "acceleration" in o]
    rows = []
    first = next(iter(comfort.values()))
    if wk:
        rows.append(["target"] + [None] * (4 * len(outs)) + [first.wk_rms_target[i] for i in wk] + [None] * 4)
    for kind, mt in comfort.items():
        rows.append([_LABELS.get(kind, kind)] + list(mt.relative_rms_error) + list(mt.peak_error)
                    + list(mt.band_rms_error) + list(mt.psd_error_db) + [mt.wk_rms_response[i] for i in wk]
                    + [mt.drive_rms[0], mt.drive_peak[0], mt.drive_stroke[0], mt.drive_velocity_peak[0]])
    band = first.band
    return (_table(head, rows).replace("&amp;sup2;", "&sup2;")
            + f"<p class='note'>Evaluation band {band[0]:g}-{band[1]:g} Hz; W_k: ISO 2631-1 weighting of the "
              f"acceleration outputs (frequency domain, gains checked against the standard's table to 0.3 %).</p>"
            + _img(fig_psd, "error PSD"))


def _baseline_section(twr, comparison, fig, outs):
    s = twr.settings
    rows = []
    for kind, c in comparison.items():
        it = c["iterations"]
        rows.append([_LABELS.get(kind, kind)] + c["controller_vaf"]
                    + ["not reached" if it is None else str(it),
                       "&ndash;" if it is None else str(c["rig_runs"])]
                    + ["not reached" if i is None else str(i) for i in c["iterations_per_output"]])
    head = (["controller (1 rig run, system point, same rig effects)"] + [f"VAF {o}" for o in outs]
            + ["baseline iterations to match", "baseline rig runs"] + [f"iterations to match {o} alone" for o in outs])
    hist = [[i] + list(twr.vaf[i]) for i in range(twr.vaf.shape[0])]
    return (f"<p>Industrial drive-file iteration (methods.md &sect;6) on the system: FRF {twr.frf_source} from "
            f"{'one random-noise run of ' + format(s.ident_seconds, 'g') + ' s' if twr.ident_runs else 'the model'} "
            f"(H1, Welch, {s.nperseg}-sample segments), regularised pseudo-inverse (beta = {s.beta:g}, coherence gate "
            f"{s.coherence_min}), band {twr.band[0]:.3g}-{twr.band[1]:.3g} Hz, alpha = {s.alpha}, "
            f"u<sub>i+1</sub> = u<sub>i</sub> + alpha H<sup>+</sup>(r - y<sub>i</sub>), up to {s.iterations} iterations. "
            f"Rig runs = {twr.ident_runs} identification run(s) + one per drive played (iteration 0 is the first).</p>"
            + _table(head, rows) + _img(fig, "baseline")
            + "<details><summary>VAF after each iteration</summary>"
            + _table(["iteration"] + [f"VAF {o}" for o in outs], hist) + "</details>")


def _box_section(ver, fig):
    d = ver.as_dict()
    outs = list(ver.output_names)
    rows = []
    for kind, w in d["worst"].items():
        rows.append([_LABELS.get(kind, kind)] + w["vaf"] + w["relative_rms_error"] + w["drive_peak"] + w["drive_stroke"]
                    + [w["spectral_radius"], w["points_limited"]])
    head = (["controller"] + [f"worst VAF {o}" for o in outs] + [f"worst rel. RMS err {o}" for o in outs]
            + ["max drive peak", "max stroke", "max spectral radius", "points with limits acting"])
    dist_rows = []
    for kind, dd in d["distribution"].items():
        for j, o in enumerate(outs):
            dist_rows.append([_LABELS.get(kind, kind), o] + dd["vaf"][j])
    wrows = []
    for kind, w in d["worst"].items():
        pt = w["vaf_point"][-1]
        wrows.append([_LABELS.get(kind, kind), w["vaf_point_label"][-1]] + [pt[k] for k in sorted(pt)])
    keys = sorted(ver.points[0])
    st = ver.settings
    effects = []
    if st.noise is not None:
        effects.append(f"measurement noise std {list(st.noise)}")
    if st.u_min is not None or st.u_max is not None or st.rate_max is not None:
        effects.append(f"actuator limits u in [{st.u_min}, {st.u_max}], rate {st.rate_max}")
    if st.nonlinear is not None:
        effects.append("nonlinear plant terms " + html.escape(json.dumps({k: dict(v) for k, v in st.nonlinear.items()})))
    unstable = {k: int(np.sum(ver.spectral_radius[k] > 1.0 + 1e-9)) for k in ver.metrics}
    warn = "".join(f"<p class='bad'>{_LABELS.get(k, k)}: closed loop unstable at {n} of {len(ver.points)} points "
                   f"(spectral radius up to {d['worst'][k]['spectral_radius']:.4f}).</p>"
                   for k, n in unstable.items() if n)
    return (f"<p>{len(ver.points)} points: {', '.join(f'{n} {lab}' for lab, n in d['labels'].items())}; "
            f"{ver.steps} steps each; same target and feed-forward drive everywhere; "
            f"{'; '.join(effects) if effects else 'linear plant, no noise, no actuator limits'}.</p>" + warn
            + _table(head, rows) + _img(fig, "box")
            + "<p>Distribution of VAF over the points (percentiles 0, 5, 50, 95, 100):</p>"
            + _table(["controller", "output", "0 %", "5 %", "50 %", "95 %", "100 %"], dist_rows, left=2)
            + "<p>Where the worst VAF of the last output occurs:</p>"
            + _table(["controller", "point"] + keys, wrows, left=2))


def write_report(res, out_dir, results: dict | None = None, *, verification=None, baseline=None) -> dict:
    """Compute the verifier's numbers for one pipeline result, write ``report.html`` (self-contained)
    and its figures as PNG into ``out_dir``; return the summary to merge into ``results.json``
    (``verification``, ``baseline``, ``comfort``, ``report``)."""
    from .verify import verify_results
    from .twr import baseline_for_results

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ver = verification if verification is not None else verify_results(res)
    # the controllers' single runs at the system point of the verification: same rig effects as the baseline
    single = {k: ver.metrics[k].vaf[ver.labels.index("system")] for k in ver.metrics}
    twr, comparison = baseline if baseline is not None else baseline_for_results(res, controller_vaf=single)
    comfort = comfort_on_system(res, band=ver.settings.band)
    band = next(iter(comfort.values())).band
    figs = {"target": _fig_target(res, out), "psd": _fig_error_psd(res, out, band),
            "baseline": _fig_baseline(twr, res, out, single), "box": _fig_box(ver, out)}
    sections = [("Problem", _problem_section(res, figs["target"])), ("Design", _design_section(res))]
    cert = _certificate_section(out)
    if cert is not None:
        sections.append(("Certificate", cert))
    sections += [
        ("VAF on the system, next to the paper", _vaf_section(res) + _tracking_figures(res, out)),
        ("Tracking, comfort and drive on the system", _comfort_section(res, comfort, figs["psd"])),
        ("Industrial baseline: drive-file iteration",
         _baseline_section(twr, comparison, figs["baseline"], list(res.problem.outputs))),
        ("Worst case over the parameter box", _box_section(ver, figs["box"])),
    ]
    page = render_page(f"{res.problem.name}: time waveform replication report", sections)
    (out / "report.html").write_text(page, encoding="utf-8")
    summary = {
        "verification": ver.as_dict(),
        "baseline": {**twr.as_dict(), "comparison": comparison},
        "comfort": {k: m.as_dict() for k, m in comfort.items()},
        "report": "report.html",
        "report_figures": {k: f"report_{k if k != 'psd' else 'error_psd'}.png" for k in figs},
    }
    return summary
