"""Stage *report* (verifier page): one self-contained ``report.html`` an engineer can hand on.

The page holds, with every figure embedded as base64 PNG (each figure is also written as a PNG file):
the problem (plant, parameters, box, target), the design (surface, reaching law, observer, invariant
zeros), the certificate summary when a checked certificate is beside the run, the VAF table (next to the
paper's where the run measures the paper's outputs), comfort and spectral metrics on the system, the
industrial drive-file iteration baseline against each controller's single run, and the worst case and
distribution over the parameter box.

It renders a finished :class:`studio.pipeline.Results` (with its verification, baseline, comfort metrics
and checked certificate summary, all computed by :mod:`studio.pipeline`); it computes nothing. The page is
a jinja2 template with autoescaping: every name, number and message of the problem file is text in the
page, never markup. The content is built as plain data (paragraphs, tables of cells, images) below.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .figures import LABELS, plot_baseline, plot_box, plot_error_psd, plot_target, psd_ratio_words
from .paper import PAPER_VAF, is_paper_example
from .pipeline import acceleration_outputs
from .verify import unstable_words

if TYPE_CHECKING:
    from .pipeline import Results

__all__ = ["write_report", "render_page", "replace_certificate", "Section", "Table", "Para", "Image", "Details"]

_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1180px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;border-bottom:2px solid #444}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #bbb}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}td,th{border:1px solid #ccc;padding:3px 8px;
text-align:right}th{background:#f0f0f0}td.l,th.l{text-align:left}img{max-width:100%;border:1px solid #ddd;
margin:.4em 0}.note{color:#555;font-size:.9em}.bad{color:#b00;font-weight:bold}.good{color:#070}
code{background:#f4f4f4;padding:0 3px}.scroll{overflow-x:auto}details{margin:.5em 0}
"""

_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{{ title }}</title><style>{{ css }}</style></head>
<body><h1>{{ title }}</h1>
{% include "sections" %}</body></html>
"""

#: the sections of a page; a section with a ``marker`` is enclosed in ``<!-- studio:NAME -->`` comments, so a
#: later command can replace it alone (:func:`replace_certificate`)
_SECTIONS = """
{%- macro block(b) -%}
{%- if b.kind == "p" %}<p{% if b.cls %} class="{{ b.cls }}"{% endif %}>{{ b.text }}</p>
{%- elif b.kind == "table" %}<div class="scroll"><table><tr>
{%- for h in b.header %}<th{% if loop.index0 < b.left %} class="l"{% endif %}>{{ h }}</th>{% endfor %}</tr>
{%- for row in b.rows %}<tr>{% for c in row %}<td{% if loop.index0 < b.left %} class="l"{% endif %}>{{ c }}</td>
{%- endfor %}</tr>{% endfor %}</table></div>
{%- elif b.kind == "img" %}<img alt="{{ b.alt }}" src="data:image/png;base64,{{ b.data }}">
{%- elif b.kind == "details" %}<details><summary>{{ b.summary }}</summary>
{%- for c in b.blocks %}{{ block(c) }}{% endfor %}</details>
{%- endif -%}
{%- endmacro -%}
{% for s in sections %}{% if s.marker %}<!-- studio:{{ s.marker }} -->{% endif %}<h2>{{ s.heading }}</h2>
{% for b in s.blocks %}{{ block(b) }}
{% endfor %}{% if s.marker %}<!-- /studio:{{ s.marker }} -->
{% endif %}{% endfor %}"""


@dataclass(frozen=True)
class Para:
    text: str
    cls: str = ""
    kind: str = "p"


@dataclass(frozen=True)
class Table:
    header: tuple
    rows: tuple
    left: int = 1
    kind: str = "table"


@dataclass(frozen=True)
class Image:
    data: str
    alt: str
    kind: str = "img"


@dataclass(frozen=True)
class Details:
    summary: str
    blocks: tuple
    kind: str = "details"


@dataclass(frozen=True)
class Section:
    heading: str
    blocks: tuple = field(default_factory=tuple)
    marker: str = ""


def _fmt(x) -> str:
    """A table cell as text: numbers to 7 significant digits, None/NaN as a dash, -inf as 'diverged'."""
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    x = float(x)
    if np.isnan(x):
        return "–"
    if np.isinf(x):
        return "diverged" if x < 0 else "∞"
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e6):
        return f"{x:.3e}"
    return f"{x:.7g}"


def _table(header, rows, *, left=1) -> Table:
    return Table(header=tuple(str(h) for h in header), rows=tuple(tuple(_fmt(c) for c in r) for r in rows), left=left)


def _unit(units, j) -> str:
    return units[j] if j < len(units) else ""


def _with_unit(text, unit) -> str:
    return f"{text} [{unit}]" if unit else text


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _env():
    import jinja2

    return jinja2.Environment(loader=jinja2.DictLoader({"page": _TEMPLATE, "sections": _SECTIONS}),
                              autoescape=True, undefined=jinja2.StrictUndefined)


def render_page(title: str, sections: Sequence[Section]) -> str:
    """A complete HTML document from a list of :class:`Section` (autoescaped jinja2 template)."""
    return _env().get_template("page").render(title=title, css=_CSS, sections=sections)


def _certificate_slot(summary) -> Section:
    """The page's certificate section: the checked certificate, or how to add one."""
    blocks = _certificate_section(summary)
    if blocks is None:
        blocks = (Para("No certificate beside this run. `studio certify PROBLEM --out FOLDER` into this run's "
                       "folder certifies the laws over the box and shows the checked certificate here.", "note"),)
    return Section("Certificate", blocks, marker="certificate")


def replace_certificate(page: str, summary: Mapping | None) -> str | None:
    """``page`` (a report.html of :func:`write_report`) with its certificate section rendered anew from
    ``summary`` (:func:`studio.pipeline.certificate_summary`); None when the page has no marked certificate
    section (a page written by an older studio)."""
    import re

    pattern = re.compile(r"<!-- studio:certificate -->.*?<!-- /studio:certificate -->\n?", flags=re.S)
    if len(pattern.findall(page)) != 1:
        return None
    html = _env().get_template("sections").render(sections=[_certificate_slot(summary)])
    return pattern.sub(lambda _: html.lstrip("\n"), page)


# ------------------------------------------------------------------------------------------------ sections


def _problem_section(res, fig_target) -> tuple:
    pr = res.problem
    units = dict(pr.parameters.units) or dict(res.symbolic.param_units)
    rows = []
    for k in pr.params_model:
        box = pr.box.get(k)
        rows.append([k, pr.params_model[k], pr.params_system[k],
                     "fixed" if box is None else f"[{box[0]:g}, {box[1]:g}]", units.get(k, "")])
    ti = res.target.info
    words = (f"ISO 8608 class {ti['road_class']} road at {ti['speed']} m/s, {ti['length']} s, seed {ti['seed']}, "
             f"driven through the system" if ti.get("source") == "iso8608" else f"target file {ti.get('file')}")
    ou, iu = list(res.symbolic.output_units), list(res.symbolic.input_units)
    outs = ", ".join(_with_unit(o, _unit(ou, j)) for j, o in enumerate(pr.outputs))
    ins = ", ".join(_with_unit(o, _unit(iu, j)) for j, o in enumerate(res.symbolic.input_names))
    return (Para(pr.description),
            Para(f"Plant {res.symbolic.name}: states {', '.join(res.symbolic.state_names)}; inputs {ins}; outputs "
                 f"{outs}; Ts = {pr.ts} s (exact zero-order hold). Design on the model, verification on the system "
                 f"and over the box."),
            _table(["parameter", "model", "system", "box", "unit"], rows),
            Para(f"Target: {words}; {ti.get('samples')} samples."), Image(fig_target, "target"))


def _zeros_text(arr) -> str:
    out = []
    for v in np.asarray(arr).ravel():
        v = complex(v)
        out.append(f"{v.real:.6g}" + (f"{v.imag:+.3g}j" if abs(v.imag) > 1e-12 else ""))
    return ", ".join(out) or "none"


def _design_section(res) -> tuple:
    d = res.design
    if d is None:
        return (Para("Feed-forward only (no feedback designed)."),)
    s = d.surface
    L = next((c.L for c in d.controllers.values() if c.L is not None), None)
    rows = [["S", np.array2string(np.asarray(s.S), precision=5)], ["M", np.array2string(np.asarray(s.M), precision=5)],
            ["Phi", np.array2string(np.asarray(d.Phi), precision=4)],
            ["L", np.array2string(np.asarray(L), precision=4) if L is not None else "none"],
            ["surface", f"{s.how}" + (f", radius {s.radius}" if s.radius is not None else "")],
            ["invariant zeros (fixed sliding modes)", _zeros_text(s.fixed)],
            ["near-fixed sliding eigenvalues", _zeros_text(s.near_fixed)],
            ["movable sliding eigenvalues", _zeros_text(s.movable)]]
    if getattr(s, "limited_by", ""):
        rows.append(["what limits the radius", s.limited_by])
    ctrl_rows = [[LABELS.get(k, k), c.Ak.shape[0], res.metrics[k]["spectral_radius"]]
                 for k, c in d.controllers.items()]
    return (_table(["item", "value"], rows), Para("Controllers (each one discrete LTI system e_y → u_fb):"),
            _table(["controller", "order", "spectral radius on the system"], ctrl_rows))


def _certificate_section(summary) -> tuple | None:
    """The certificate beside the run, only as :func:`studio.pipeline.certificate_summary` checked it."""
    if summary is None:
        return None
    if not summary.get("valid"):
        return (Para(f"certificate.json is not shown: it does not check against this run's problem "
                     f"({summary.get('reason', '')}).", "bad"),)
    rows = []
    for kind, c in dict(summary.get("controllers", {})).items():
        rows.append([LABELS.get(kind, kind), str(c.get("method", "")), bool(c.get("strict")), c.get("rate"),
                     c.get("complement_rate"), c.get("gamma"), bool(c.get("unit_circle_mode")),
                     " ".join([str(c.get("statement") or "")]
                              + [f"{head}: {c[key]}" for head, key in (("why", "reason"), ("try", "next_step"))
                                 if c.get(key)])])
    blocks = [Para(f"From certificate.json, re-checked against this problem without any solver (format "
                   f"{summary.get('format')}, digest {str(summary.get('digest', ''))[:16]}…; re-check with "
                   f"`studio check certificate.json`).")]
    if summary.get("verdict"):
        blocks.append(Para(str(summary["verdict"])))
    blocks.append(_table(["controller", "method", "strict", "certified rate", "rate off z=1",
                          "parameter margin gamma", "z = 1 mode", "what is proven"], rows))
    return tuple(blocks)


def _tracking_figures(res, out) -> tuple:
    """The tracking figures of :func:`studio.figures.plot_tracking` (paper Figs 3-6), when written."""
    parts = []
    for kind in res.simulations:
        fp = Path(out) / f"tracking_{kind}.png"
        if fp.exists():
            parts.append(Image(_b64(fp.read_bytes()), f"tracking {kind}"))
    if not parts:
        return ()
    return (Details("Target vs response and error, per controller (as the paper's Figs 3-6)", tuple(parts)),)


def _vaf_section(res) -> tuple:
    outs = list(res.problem.outputs)
    units = list(res.symbolic.output_units)
    paper = is_paper_example(res.problem, res.model.input_names)
    head = ["controller"] + [f"VAF {o} [%]" for o in outs] + ([f"paper {o} [%]" for o in outs] if paper else [])
    head += [_with_unit(f"RMS error {o}", _unit(units, j)) for j, o in enumerate(outs)]
    rows = []
    for kind, met in res.metrics.items():
        if met.get("unstable"):  # no VAF (nor error) of a loop that grows: UNSTABLE with its radius in every cell
            word = unstable_words(met["spectral_radius"])
            row = [LABELS.get(kind, kind)] + [word] * len(outs)
            if paper:
                row += list(PAPER_VAF.get(kind, (None, None)))
            rows.append(row + [word] * len(outs))
            continue
        row = [LABELS.get(kind, kind)] + list(met["vaf"])
        if paper:
            row += list(PAPER_VAF.get(kind, (None, None)))
        row += list(met["rms_error"])
        rows.append(row)
    note = "VAF = (1 - var(y - r)/var(y)) x 100 (the paper's definition)."
    if paper:
        note = "Paper: measured road target (not available); here the target of the Problem section. " + note
    return (_table(head, rows), Para(note, "note"))


def _comfort_section(res, comfort, fig_psd) -> tuple:
    outs = list(res.problem.outputs)
    units = list(res.symbolic.output_units)
    du = _unit(list(res.symbolic.input_units), 0)
    wk = acceleration_outputs(res.symbolic)
    first = next(iter(res.verification.metrics.values()))  # the target's W_k and the band: the same at every point
    band = first.band
    head = (["controller"] + [f"RMS err / RMS target {o} [-]" for o in outs]
            + [_with_unit(f"peak err {o}", _unit(units, j)) for j, o in enumerate(outs)]
            + [_with_unit(f"band RMS err {o}", _unit(units, j)) for j, o in enumerate(outs)]
            + [f"error PSD / target PSD in {band[0]:g}-{band[1]:g} Hz, {o} [dB]" for o in outs]
            + [f"W_k a_w {outs[i]} [m/s²]" for i in wk]
            + [_with_unit("drive RMS", du), _with_unit("drive peak", du), _with_unit("stroke", du),
               _with_unit("drive vel. peak", f"{du}/s" if du else "")])
    rows = []
    if wk:
        rows.append(["target"] + [None] * (4 * len(outs)) + [first.wk_rms_target[0, i] for i in wk] + [None] * 4)
    ncol = len(head) - 1
    for kind, met in res.metrics.items():
        if met.get("unstable"):
            rows.append([LABELS.get(kind, kind)] + [unstable_words(met["spectral_radius"])] * ncol)
    for kind, mt in comfort.items():
        rows.append([LABELS.get(kind, kind)] + list(mt.relative_rms_error) + list(mt.peak_error)
                    + list(mt.band_rms_error) + list(mt.psd_error_db) + [mt.wk_rms_response[i] for i in wk]
                    + [mt.drive_rms[0], mt.drive_peak[0], mt.drive_stroke[0], mt.drive_velocity_peak[0]])
    return (_table(head, rows),
            Para(f"Evaluation band {band[0]:g}-{band[1]:g} Hz. RMS err / RMS target: RMS(y - r) / RMS(r) over the "
                 f"record; peak err: max |y - r|; band RMS err: RMS of y - r within the band; error PSD / target PSD: "
                 f"{psd_ratio_words(band)}. W_k: ISO 2631-1 weighting of the acceleration outputs "
                 f"(frequency domain, gains checked against the standard's table to 0.3 %).", "note"),
            Image(fig_psd, "error PSD"))


def _baseline_section(twr, comparison, fig, outs) -> tuple:
    s = twr.settings
    rows = []
    for kind, c in comparison.items():
        if c.get("unstable"):  # a law unstable on the system: no single run to compare with
            rows.append([LABELS.get(kind, kind)] + [c["unstable"]] * (len(outs) + 2 + len(outs)))
            continue
        it = c["iterations"]
        rows.append([LABELS.get(kind, kind)] + c["controller_vaf"]
                    + ["not reached" if it is None else str(it), "–" if it is None else str(c["rig_runs"])]
                    + ["not reached" if i is None else str(i) for i in c["iterations_per_output"]])
    head = (["controller (1 rig run, system point, same rig effects)"] + [f"VAF {o} [%]" for o in outs]
            + ["baseline iterations to match", "baseline rig runs"] + [f"iterations to match {o} alone" for o in outs])
    hist = [[i] + list(twr.vaf[i]) for i in range(twr.vaf.shape[0])]
    ident = f"one random-noise run of {s.ident_seconds:g} s" if twr.ident_runs else "the model"
    return (Para(f"Industrial drive-file iteration (docs/methods.md §6) on the system: FRF {twr.frf_source} "
                 f"from {ident} (H1, Welch, {s.nperseg}-sample segments), regularised pseudo-inverse "
                 f"(beta = {s.beta:g}, coherence gate {s.coherence_min}), band {twr.band[0]:.3g}-{twr.band[1]:.3g} Hz, "
                 f"alpha = {s.alpha}, "
                 f"u_(i+1) = u_i + alpha H+ (r - y_i), up to {s.iterations} iterations. Rig runs = {twr.ident_runs} "
                 f"identification run(s) + one per drive played (iteration 0 is the first)."),
            _table(head, rows), Image(fig, "baseline"),
            Details("VAF after each iteration", (_table(["iteration"] + [f"VAF {o} [%]" for o in outs], hist),)))


def _box_section(ver, fig, units, drive_unit) -> tuple:
    d = ver.as_dict()
    outs = list(ver.output_names)
    rows = []
    for kind, w in d["worst"].items():
        if w["unstable_points"]:  # the worst case of a law unstable somewhere in the box is that instability
            word = f"{unstable_words(w['spectral_radius'])} at {w['unstable_points']} points"
            n = 2 * len(outs) + len(w["drive_peak"]) + len(w["drive_stroke"])
            rows.append([LABELS.get(kind, kind)] + [word] * n + [w["spectral_radius"], w["points_limited"]])
            continue
        rows.append([LABELS.get(kind, kind)] + w["vaf"] + w["relative_rms_error"] + w["drive_peak"]
                    + w["drive_stroke"] + [w["spectral_radius"], w["points_limited"]])
    head = (["controller"] + [f"worst VAF {o} [%]" for o in outs]
            + [f"worst RMS err / RMS target {o} [-]" for o in outs]
            + [_with_unit("max drive peak", drive_unit), _with_unit("max stroke", drive_unit),
               "max spectral radius", "points with limits acting"])
    dist_rows = []
    for kind, dd in d["distribution"].items():
        for j, o in enumerate(outs):
            over = (f"{dd['vaf_points']} stable points ({dd['unstable_points']} UNSTABLE: no VAF)"
                    if dd["unstable_points"] else f"all {dd['vaf_points']} points")
            dist_rows.append([LABELS.get(kind, kind), o, over] + dd["vaf"][j])
    wrows = []
    for kind, w in d["worst"].items():
        pt = w["vaf_point"][-1]
        where = w["vaf_point_label"][-1] + (" (largest spectral radius: UNSTABLE)" if w["unstable_points"] else "")
        wrows.append([LABELS.get(kind, kind), where] + [pt[k] for k in sorted(pt)])
    keys = sorted(ver.points[0])
    st = ver.settings
    effects = []
    if st.noise is not None:
        effects.append("measurement noise std " + ", ".join(_with_unit(f"{v:g}", _unit(units, j))
                                                             for j, v in enumerate(st.noise)))
    if st.u_min is not None or st.u_max is not None or st.rate_max is not None:
        effects.append(f"actuator limits u in [{st.u_min}, {st.u_max}] {drive_unit}, rate {st.rate_max}")
    if st.nonlinear is not None:
        effects.append("nonlinear plant terms " + json.dumps(st.as_dict()["nonlinear"]))
    blocks = [Para(f"{len(ver.points)} points: {', '.join(f'{n} {lab}' for lab, n in d['labels'].items())}; "
                   f"{ver.steps} steps each; same target and feed-forward drive everywhere; "
                   f"{'; '.join(effects) if effects else 'linear plant, no noise, no actuator limits'}.")]
    for k in ver.metrics:
        if d["worst"][k]["unstable_points"]:
            blocks.append(Para(f"{LABELS.get(k, k)}: closed loop {d['worst'][k]['why_no_vaf']}.", "bad"))
    blocks += [_table(head, rows), Image(fig, "box"),
               Para("Distribution of VAF over the points (percentiles 0, 5, 50, 95, 100):"),
               _table(["controller", "output", "over", "0 %", "5 %", "50 %", "95 %", "100 %"], dist_rows, left=3),
               Para("Where the worst VAF of the last output occurs:"),
               _table(["controller", "point"] + keys, wrows, left=2)]
    return tuple(blocks)


def figure_jobs(res: Results, out_dir: str | Path) -> dict:
    """The report's figures as jobs ``name -> (plot function, keyword arguments)`` (each writes its PNG into
    ``out_dir`` and returns its bytes), for :func:`write_report` to draw, alone or with the run's other figures
    (:func:`studio.cores.parallel_calls`)."""
    out = Path(out_dir)
    ver = res.verification
    twr, single = res.baseline.result, res.baseline.single_run_vaf
    band = next(iter(ver.metrics.values())).band
    unstable = {k: unstable_words(m["spectral_radius"]) for k, m in res.metrics.items() if m.get("unstable")}
    outs = list(res.problem.outputs)
    units = list(res.symbolic.output_units)
    r = np.asarray(res.target.r)
    ts = res.problem.ts
    return {
        "target": (plot_target, dict(t=np.asarray(res.target.t), r=r, ts=ts, names=outs, units=units,
                                     path=out / "report_target.png")),
        "psd": (plot_error_psd, dict(r=r, ys={k: np.asarray(s.y) for k, s in res.simulations.items()
                                                          if k not in unstable}, ts=ts,
                                     names=outs, units=units, band=band, path=out / "report_error_psd.png")),
        "baseline": (plot_baseline, dict(
            vaf_history=twr.vaf, single=single, names=outs, path=out / "report_baseline.png",
            title=f"drive-file iteration on the system (alpha = {twr.settings.alpha}, band {twr.band[0]:.2f}-"
                  f"{twr.band[1]:.1f} Hz, FRF {twr.frf_source}) vs one run of each controller"
                  + "".join(f"\n{k}: {w} on the system, no run to compare" for k, w in unstable.items()))),
        "box": (plot_box, dict(ver=ver, path=out / "report_box.png")),
    }


def write_report(res: Results, out_dir: str | Path, *, figures: Mapping[str, bytes] | None = None) -> dict:
    """Write ``report.html`` (self-contained) and its figures as PNG into ``out_dir`` for one finished
    run (verification and baseline included); return the summary to merge into ``results.json``
    (``verification``, ``baseline``, ``comfort``, ``report``). ``figures``: the PNG bytes of
    :func:`figure_jobs` already drawn (and written); None: drawn here."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ver = res.verification
    twr, comparison = res.baseline.result, res.baseline.comparison
    comfort = res.comfort
    outs = list(res.problem.outputs)
    units = list(res.symbolic.output_units)
    if figures is None:
        figures = {name: fn(**kw) for name, (fn, kw) in figure_jobs(res, out).items()}
    figs = {name: _b64(figures[name]) for name in ("target", "psd", "baseline", "box")}
    paper = is_paper_example(res.problem, res.model.input_names)
    sections = [Section("Problem", _problem_section(res, figs["target"])), Section("Design", _design_section(res))]
    sections.append(_certificate_slot(res.certificate))
    drive_unit = _unit(list(res.symbolic.input_units), 0)
    sections += [
        Section("VAF on the system" + (", next to the paper" if paper else ""),
                _vaf_section(res) + _tracking_figures(res, out)),
        Section("Tracking, comfort and drive on the system", _comfort_section(res, comfort, figs["psd"])),
        Section("Industrial baseline: drive-file iteration",
                _baseline_section(twr, comparison, figs["baseline"], outs)),
        Section("Worst case over the parameter box", _box_section(ver, figs["box"], units, drive_unit)),
    ]
    page = render_page(f"{res.problem.name}: time waveform replication report", sections)
    (out / "report.html").write_text(page, encoding="utf-8")
    summary = {
        "verification": ver.as_dict(),
        "baseline": {**twr.as_dict(), "comparison": dict(comparison)},
        "comfort": {k: m.as_dict() for k, m in comfort.items()},
        "report": "report.html",
        "report_figures": {k: f"report_{k if k != 'psd' else 'error_psd'}.png" for k in figs},
    }
    if res.certificate is not None:
        summary["certificate"] = dict(res.certificate)
    return summary
