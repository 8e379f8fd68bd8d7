"""Stage *report*: results.json, figures (PNG) and the printed VAF table.

Figures follow the paper's Figs 3-6: per controller, per output, target vs response and the error.
"""

from __future__ import annotations

import json
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .certificate import UNIT_TOL  # radii within this of 1: the z = 1 mode (marginal, not growing; README)
from .errors import OutputError
from .figures import LABELS, plot_tracking, plot_validation
from .paper import PAPER_VAF, is_paper_example
from .verify import unstable_words

if TYPE_CHECKING:
    from .pipeline import Iteration, Results

__all__ = ["results_dict", "write_results", "update_certificate", "vaf_table", "headline", "versions",
           "iteration_dict", "write_iteration", "iteration_text"]



def versions() -> dict:
    """Package versions for provenance (architecture.md rule 8)."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("studio", "numpy", "scipy", "casadi", "control", "slycot", "cvxpy", "clarabel", "matplotlib"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def _zeros_list(z) -> list:
    return [[float(np.real(v)), float(np.imag(v))] for v in np.asarray(z).ravel()]


def results_dict(res: Results) -> dict:
    """The JSON report of one :func:`studio.pipeline.run` (schema in README.md)."""
    d = res.design
    ctrls = {}
    controllers = d.controllers if d is not None else {}
    for kind, met in res.metrics.items():
        entry = dict(met)
        entry["label"] = LABELS.get(kind, kind)
        entry["lti"] = controllers[kind].as_dict() if kind in controllers else {}
        ctrls[kind] = entry
    design = _design_dict(d) if d is not None else {}
    return {
        "problem": res.problem.name,
        "description": res.problem.description,
        "outputs": list(res.problem.outputs),
        "inputs": list(res.model.input_names),
        "units": {"outputs": list(res.symbolic.output_units), "inputs": list(res.symbolic.input_units)},
        "quantities": {"outputs": list(res.symbolic.output_quantities),
                       "inputs": list(res.symbolic.input_quantities)},
        "ts": res.problem.ts,
        "target": dict(res.target.info) | {"rms": np.sqrt(np.mean(np.asarray(res.target.r) ** 2, axis=0)).tolist()},
        "controllers": ctrls,
        "headline": headline(res),
        "design": design,
        "feedforward": {"method": res.drive.method,
                        **_jsonable(res.drive.report.to_json() if res.drive.report is not None else {})},
        "parameters": {"model": dict(res.problem.params_model), "system": dict(res.problem.params_system),
                       "box": {k: list(v) for k, v in res.problem.box.items()}},
        "paper_vaf": ({k: list(v) for k, v in PAPER_VAF.items()}
                      if is_paper_example(res.problem, res.model.input_names) else None),
        "provenance": {"problem_file": str(res.problem.path) if res.problem.path else None,
                       "problem_sha256": res.problem.file_hash, "versions": versions()},
        "acceptance": {k: (a if isinstance(a, str) else a.as_dict()) for k, a in (res.acceptance or {}).items()},
    }


def _acceptance_line(res) -> str:
    """One line: which single runs on the system pass every criterion of [acceptance], and what fails."""
    parts = []
    for kind, a in (res.acceptance or {}).items():
        name = LABELS.get(kind, kind)
        if isinstance(a, str):
            parts.append(f"{name}: not judged ({a})")
        elif a.passed:
            parts.append(f"{name}: accepted")
        else:
            fails = a.failures()
            what = (", ".join(f"{c.name} of {c.output}" for c in fails) if len(fails) <= 3 else
                    f"{len(fails)} of {len(a.criteria)}: " + ", ".join(dict.fromkeys(c.name for c in fails)))
            parts.append(f"{name}: NOT accepted ({what})")
    return "acceptance on the ideal system ([acceptance]; studio assess judges a measured run): " + "; ".join(parts)


def _design_dict(d) -> dict:
    surface = d.surface
    L = next((c.L for c in d.controllers.values() if c.L is not None), None)
    return {
        "S": np.asarray(surface.S).tolist(),
        "M": np.asarray(surface.M).tolist(),
        "Phi": np.asarray(d.Phi).tolist(),
        "L": np.asarray(L).tolist() if L is not None else [],
        "surface": {"how": surface.how, "radius": surface.radius},
        "invariant_zeros": _zeros_list(surface.fixed),
        "near_fixed_sliding_eigenvalues": _zeros_list(surface.near_fixed),
        "movable_sliding_eigenvalues": _zeros_list(surface.movable),
        "sliding_eigenvalues": _zeros_list(surface.eigenvalues),
        "canonical_sizes": {"x0": d.canonical.sizes[0], "x1": d.canonical.sizes[1],
                            "y1": d.canonical.sizes[2], "y2": d.canonical.sizes[3]},
        "rank_tol": d.canonical.tol,
        "how": "certified" if d.choices is not None else "as given",
        "laws": {kind: _law_dict(c, (d.choices or {}).get(kind)) for kind, c in d.controllers.items()},
    }


def _law_dict(c, choice) -> dict:
    """One law's own design data (each law may have its own surface, Φ and gain in the certified design)."""
    out = {"S": np.asarray(c.S).tolist(), "Phi": np.asarray(c.Phi).tolist(),
           "L": None if c.L is None else np.asarray(c.L).tolist(), "anti_windup": c.Baw is not None}
    if choice is not None:
        out["chosen"] = choice["name"]
        out["certified"] = choice["certified"]
        out["rule"] = choice["rule"]
        out["candidates"] = [{k: row.get(k) for k in ("name", "worst_vaf", "spectral_radius", "growing", "certified",
                                                      "meets_goal", "nominal_vaf", "nominal_ok")}
                             for row in choice["table"]]
    return out


def _jsonable(x):
    """Strict JSON: arrays to lists, numpy scalars to Python, non-finite numbers to None (``null``; the
    key ``"nonfinite"`` of a run's results says where a value was not finite and why)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, complex):
        return [_jsonable(x.real), _jsonable(x.imag)]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x




def _certified(res, kind):
    """True/False where the run knows (the certified design, or a checked certificate beside it), else None."""
    d = res.design
    if d is not None and d.choices is not None and kind in d.choices:
        return bool(d.choices[kind]["certified"])
    return _certificate_says(res.certificate, kind)


def _certificate_says(summary, kind):
    """True/False for a law of a checked certificate summary, None when it does not speak for the law."""
    if summary and summary.get("valid") and kind in (summary.get("controllers") or {}):
        c = summary["controllers"][kind]
        return c.get("rate") is not None or c.get("complement_rate") is not None
    return None


def headline(res: Results) -> dict:
    """Per law the numbers a rig engineer judges it by: VAF per output on the ideal linear system, on the
    system with the rig effects of ``[verify]`` (noise, actuator limits, nonlinear terms), and the worst over
    the points of the parameter box with those effects; the largest closed-loop spectral radius over the box
    and how many points are unstable. Without a verification only the ideal system is known.

    Where the loop is unstable (:func:`studio.verify.is_unstable`: on the system for ``ideal`` and ``rig``, at
    any point of the box for ``worst``) there is no VAF: the entry is None and ``<entry>_why_null`` says why
    (the radius); :func:`vaf_table` prints it as UNSTABLE."""
    ver = res.verification
    out = {}
    for kind, met in res.metrics.items():
        row = {"ideal": None if met.get("unstable") else list(met["vaf"]),
               "ideal_spectral_radius": met["spectral_radius"],
               "certified": None if kind == "ff" else _certified(res, kind)}
        if met.get("unstable"):
            row["ideal_why_null"] = met["why_no_vaf"]
        if ver is not None and kind in ver.metrics:
            i_sys = ver.labels.index("system")
            w = ver.worst(kind)
            rho = np.asarray(ver.spectral_radius[kind])
            sys_bad = bool(ver.unstable(kind)[i_sys])
            row |= {"rig": None if sys_bad else [float(v) for v in ver.metrics[kind].vaf[i_sys]],
                    "worst": None if w["unstable_points"] else w["vaf"],
                    "worst_at": w["vaf_point_label"], "worst_spectral_radius": w["spectral_radius"],
                    "worst_spectral_radius_at": w["spectral_radius_point"],
                    "unstable_points": w["unstable_points"], "points": len(ver.points),
                    "rig_effects": res.problem.verify.has_rig_effects}
            if sys_bad:
                row["rig_why_null"] = (f"{unstable_words(rho[i_sys])} on the system: the closed loop grows without "
                                       f"bound, no VAF")
            if w["unstable_points"]:
                row["worst_why_null"] = w["why_no_vaf"]
        out[kind] = row
    return out


def _vaf_cells(row, key, j) -> str:
    """One VAF cell of :func:`vaf_table`: the number, UNSTABLE with the radius where the loop grows, or
    'diverged' where a stable loop's run did not stay finite (rig effects)."""
    v = row.get(key)
    if v is None:
        rho = row["ideal_spectral_radius"] if key in ("ideal", "rig") else row["worst_spectral_radius"]
        return _unstable_cell(rho)
    return f"{v[j]:.3f}" if np.isfinite(v[j]) else "diverged"


def _unstable_cell(rho) -> str:
    return f"UNSTABLE |z|={_radius_digits(rho)}"


def _radius_digits(rho) -> str:
    return unstable_words(rho).removeprefix("UNSTABLE (spectral radius ").removesuffix(")")


def _rho_text(rho, unstable) -> str:
    if rho is None:
        return "-"
    if unstable:
        return f"{rho:.4f} UNSTABLE"
    if abs(rho - 1.0) <= UNIT_TOL:
        return "1 (z = 1 mode)"
    return f"{rho:.4f}"


def _cert_text(certified, kind) -> str:
    if kind == "ff":
        return ""
    return {True: "yes", False: "NO"}.get(certified, "not checked")


def _grid(rows, *, right_from=1) -> list[str]:
    """Rows of cells as text lines, each column as wide as its widest cell (numbers right-aligned)."""
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) if j < right_from else c.rjust(w) for j, (c, w) in enumerate(zip(r, widths)))
            .rstrip() for r in rows]


def _grouped(groups, rows) -> list[str]:
    """Like :func:`_grid`, with a first header line of group labels ``[(label, n_columns), ...]`` spanning
    their columns (a label wider than its columns widens the group's last column)."""
    ncol = len(rows[0])
    widths = [max(len(r[j]) for r in rows) for j in range(ncol)]
    j = 0
    for label, n in groups:
        span = sum(widths[j : j + n]) + 2 * (n - 1)
        if len(label) > span:
            widths[j + n - 1] += len(label) - span
        j += n
    lines = []
    j, parts = 0, []
    for label, n in groups:
        span = sum(widths[j : j + n]) + 2 * (n - 1)
        parts.append(label.rjust(span) if n == 1 and j > 0 else label.center(span) if n > 1 else label.ljust(span))
        j += n
    lines.append("  ".join(parts).rstrip())
    for r in rows:
        lines.append("  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(zip(r, widths)))
                     .rstrip())
    return lines


def vaf_table(res: Results, *, paper: bool = True) -> str:
    """The table ``studio run`` prints: per law the VAF per output (%) on the ideal system, on the rig and
    the worst over the box, with the largest closed-loop spectral radius over the box; the paper's VAF only
    where the run measures the paper's outputs. Columns are sized to their content."""
    outs = list(res.problem.outputs)
    hl = headline(res)
    show_paper = paper and is_paper_example(res.problem, res.model.input_names)
    verified = res.verification is not None
    groups = [("ideal system", "ideal")]
    if verified:  # without rig effects the rig column would repeat the ideal one
        groups += [("on the rig", "rig")] if res.problem.verify.has_rig_effects else []
        groups += [(f"worst over the box ({len(res.verification.points)} points)", "worst")]
    short = {"ideal": "ideal", "rig": "rig", "worst": "worst"}
    sub = [short[key] for _, key in groups] + (["paper"] if show_paper else [])
    npts = len(res.verification.points) if verified else 0
    last = (f"max |z|, {npts} pts" if verified else "|z| system")
    wide = len(outs) <= 3
    lines = []
    if wide:  # one group of columns per output: ideal / rig / worst (/ paper)
        spans = [("", 1)] + [(f"VAF {o} [%]", len(sub)) for o in outs] + [("spectral radius", 1), ("", 1)]
        rows = [["law", *(sub * len(outs)), last, "certified"]]
        for kind, row in hl.items():
            cells = [LABELS.get(kind, kind)]
            pv = PAPER_VAF.get(kind, (float("nan"),) * len(outs))
            for j in range(len(outs)):
                cells += [_vaf_cells(row, key, j) for _, key in groups]
                if show_paper:
                    cells.append(f"{pv[j]:.1f}")
            rho = row.get("worst_spectral_radius", row["ideal_spectral_radius"])
            cells.append(_rho_text(rho, row.get("unstable_points", 0)))
            cells.append(_cert_text(row.get("certified"), kind))
            rows.append(cells)
        body = _grouped(spans, rows)
        lines += body[:2] + ["-" * max(len(x) for x in body)] + body[2:]
    else:  # one row per law and output
        head = ["law", "output", *[f"{short[key]} VAF [%]" for _, key in groups], f"spectral radius ({last})",
                "certified"]
        rows = [head]
        for kind, row in hl.items():
            rho = row.get("worst_spectral_radius", row["ideal_spectral_radius"])
            for j, o in enumerate(outs):
                cells = [LABELS.get(kind, kind) if j == 0 else "", o]
                cells += [_vaf_cells(row, key, j) for _, key in groups]
                cells.append(_rho_text(rho, row.get("unstable_points", 0)) if j == 0 else "")
                cells.append(_cert_text(row.get("certified"), kind) if j == 0 else "")
                rows.append(cells)
        body = _grid(rows, right_from=2)
        lines += body[:1] + ["-" * max(len(x) for x in body)] + body[1:]
    for kind, row in hl.items():
        if row.get("ideal") is None:
            lines.append(f"! {LABELS.get(kind, kind)}: {row['ideal_why_null']}")
        if row.get("unstable_points"):
            lines.append(f"! {LABELS.get(kind, kind)}: unstable at {row['unstable_points']} of {row['points']} points "
                         f"of the box (spectral radius up to {row['worst_spectral_radius']:.4f})")
    lines.append("target: " + _target_words(res.target.info) + (
        "; paper: Monsees & Scherpen's table, on their measured road (not available)" if show_paper else ""))
    shown = [key for _, key in groups]  # the legend explains only the columns shown
    lines.append("ideal: the linear system of [parameters.system]" + (
        "; rig: the same with the [verify] noise, actuator limits and nonlinear terms" if "rig" in shown else "") + (
        "; worst: lowest VAF over the model, system and box points" + (" with those effects" if "rig" in shown else "")
        if "worst" in shown else ""))
    d = res.design
    if d is not None and d.choices is not None:
        for kind, ch in d.choices.items():
            lines.append(f"{LABELS.get(kind, kind)}: the certified design '{ch['name']}'"
                         + ("" if ch["certified"] else " (NOT certified over the box: no candidate was)"))
    for kind, met in res.metrics.items():
        mg = met.get("actuator_margin")
        if mg:
            z = "-".join(f"{x:g}" for x in mg["zetas"])
            where = f"the {mg['points']} model, system and box-corner points"
            if mg["f_min"] is None and mg["max_delay"] is None:
                lines.append(f"{LABELS.get(kind, kind)}: no actuator margin: unstable at some of {where} already "
                             f"with the plant's own actuator")
                continue
            f = (f"unstable with a servo of {mg['f_anchor']:g} Hz (zeta {z}) already" if mg["f_min"] is None
                 else f"stable with a servo from {mg['f_anchor']:g} Hz down to {mg['f_min']:.3g} Hz (zeta {z})")
            k = ("unstable with no delay" if mg["max_delay"] is None
                 else f"a delay of up to {mg['max_delay']} sample(s) with the plant's own actuator")
            lines.append(f"{LABELS.get(kind, kind)}: {f}; {k}; at {where} (actuator margin)")
    lines.append("certified: stability over the whole box proven (yes/NO) by the design; 'not checked': run studio "
                 "certify PROBLEM --out <this run's folder> (report.html then shows the checked certificate)")
    if any(row.get(key) is None for row in hl.values() for key in ("ideal", "rig", "worst") if key in row):
        lines.append("UNSTABLE |z|=...: the closed loop grows there (spectral radius above 1), so it has no VAF")
    if res.acceptance:
        lines.append(_acceptance_line(res))
    lines.append("VAF = (1 - var(y - r)/var(y)) x 100; |z| = 1 is the invariant zero z = 1 (marginal, not growing): "
                 "README.md, 'What the numbers mean'")
    return "\n".join(lines)


def _target_words(info) -> str:
    if info.get("source") == "iso8608":
        return (f"ISO 8608 class {info['road_class']} road at {info['speed']} m/s, {info['length']} s, seed "
                f"{info['seed']}, driven through the system")
    notes = [str(n).split(": ", 1)[-1] for n in info.get("notes", ())]
    return f"target file {info.get('file')}" + "".join(f"; {n}" for n in notes)


def write_results(res: Results, out_dir: str | Path, *, report: bool = False) -> dict:
    """Write ``results.json`` and one PNG per controller into ``out_dir``; returns the JSON dict.

    Renders a finished :class:`studio.pipeline.Results` only: the identification files when the design
    model was identified (``identification/``), and with ``report`` (which needs a result computed with
    the verifier, ``run(..., verify=True, baseline=True)``) ``report.html`` and its summary in
    ``results.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = results_dict(res)
    figs = {}
    units = list(res.symbolic.output_units)
    jobs = []
    for kind, sim in res.simulations.items():
        fp = out / f"tracking_{kind}.png"
        met = res.metrics[kind]
        jobs.append((plot_tracking, dict(t=np.asarray(res.target.t), r=np.asarray(res.target.r), y=np.asarray(sim.y),
                                         names=list(res.problem.outputs), units=units, vaf=met["vaf"],
                                         unstable=unstable_words(met["spectral_radius"]) if met.get("unstable")
                                         else None, path=fp,
                                         title=f"{res.problem.name}: {LABELS.get(kind, kind)} on the system")))
        figs[kind] = fp.name
    report_jobs = {}
    if report:
        if res.verification is None or res.baseline is None:
            raise OutputError("report.html needs the box verification and the baseline: run the pipeline with "
                              "verify=True, baseline=True")
        from .html import figure_jobs

        report_jobs = figure_jobs(res, out)
    # every figure of the run drawn at once, on the idle cores (the drawing is most of a report run's time)
    from .cores import parallel_calls

    drawn = parallel_calls(jobs + list(report_jobs.values()))
    report_figures = dict(zip(report_jobs, drawn[len(jobs):]))
    d["figures"] = figs
    # the drive a rig plays, and what the model and the system are predicted to answer to it alone
    from .io.drive import write_drive, write_predicted

    units = list(res.symbolic.input_units) or [""] * res.model.m
    write_drive(out, np.asarray(res.drive.u_ff), names=list(res.model.input_names), units=units, ts=res.problem.ts)
    from .pipeline import output_units

    write_predicted(out, model=np.asarray(res.drive.y_d), system=np.asarray(res.simulations["ff"].y),
                    names=list(res.problem.outputs), ts=res.problem.ts, units=output_units(res.problem, res.symbolic))
    d["drive"] = {"csv": "drive.csv", "rpc3": "drive.tim", "predicted_model": "predicted_model.csv",
                  "predicted_system": "predicted_system.csv", "note": "the feed-forward drive u_ff (drive units); "
                  "predicted_*: the response of the design model and of the system to u_ff alone"}
    if res.identification is not None:  # design model identified from a record (studio.io.identification)
        from functools import partial

        from .io.identification import write_identification

        ident = res.identification
        sysm = (res.system.A, res.system.B, res.system.C, res.system.D)
        d["identification"] = write_identification(ident.model, ident.validation, out / "identification",
                                                   record=ident.record.name, true_model=sysm,
                                                   plot=partial(plot_validation, output_units=units,
                                                                input_units=list(res.symbolic.input_units)))
    if res.timing is not None:
        d["timing"] = dict(res.timing)
    if report:
        from .html import write_report

        d.update(write_report(res, out, figures=report_figures))
    from .io.outdir import file_digests

    d["files"] = file_digests(out)  # every file of the run with its SHA-256; results.json is written last
    nonfinite = _nonfinite(d)
    if nonfinite:
        d["nonfinite"] = nonfinite
    (out / "results.json").write_text(json.dumps(_jsonable(d), indent=2, allow_nan=False))
    return d


def update_certificate(run_dir: str | Path, out_dir: str | Path, summary: Mapping) -> str:
    """A run folder's report after ``studio certify`` into it, without re-running the design: from the run's
    ``run_dir``, write into ``out_dir`` its ``report.html`` with the certificate section rendered from
    ``summary`` (the checked certificate, :func:`studio.pipeline.certificate_summary`) and its ``results.json``
    with that summary (``"certificate"``), the headline's ``certified`` of the laws the certificate speaks for
    (a certified design keeps its own) and the report's new SHA-256. Returns what was updated, in words."""
    import hashlib

    from .html import replace_certificate

    run_dir, out_dir = Path(run_dir), Path(out_dir)
    try:
        data = json.loads((run_dir / "results.json").read_text())
        page = (run_dir / "report.html").read_text(encoding="utf-8") if (run_dir / "report.html").is_file() else None
    except (OSError, ValueError) as exc:
        raise OutputError(f"cannot read the run in {str(run_dir)!r} to update it: {exc}") from None
    laws = (data.get("design") or {}).get("laws") or {}
    for kind, row in (data.get("headline") or {}).items():
        says = _certificate_says(summary, kind)
        if kind != "ff" and says is not None and "certified" not in (laws.get(kind) or {}):
            row["certified"] = says
    data["certificate"] = dict(summary)
    done = "results.json"
    if page is not None:
        new = replace_certificate(page, summary)
        if new is None:
            done += " (report.html was written by an older studio and is left as it was: run studio run again)"
        else:
            (out_dir / "report.html").write_text(new, encoding="utf-8")
            data.setdefault("files", {})["report.html"] = hashlib.sha256(new.encode("utf-8")).hexdigest()
            done = "report.html and results.json"
    (out_dir / "results.json").write_text(json.dumps(_jsonable(data), indent=2, allow_nan=False))
    return done


def _nonfinite(x, path="") -> dict:
    """``{json path: reason}`` of every number that is not finite (strict JSON writes them as null)."""
    out = {}
    if isinstance(x, dict):
        for k, v in x.items():
            out |= _nonfinite(v, f"{path}/{k}")
    elif isinstance(x, (list, tuple, np.ndarray)):
        for i, v in enumerate(list(x)):
            out |= _nonfinite(v, f"{path}[{i}]")
    elif isinstance(x, (float, np.floating)) and not np.isfinite(x):
        if np.isnan(x):
            why = "not defined here (e.g. an ISO 2631 W_k figure of an output that is no acceleration)"
        else:
            why = (f"{'+' if x > 0 else '-'}inf: the run diverged at this point (an unstable loop)"
                   + (" or its response has no variance" if "vaf" in path else ""))
        out[path] = why
    return out


# ------------------------------------------------------------------------------------------ studio iterate


def iteration_dict(it: Iteration) -> dict:
    """The JSON report of one :func:`studio.pipeline.iterate` (results.json of the new folder): what the next
    ``studio iterate`` needs (the law's state space and design data, the target, the provenance) and the
    ``"iteration"`` record."""
    prev = it.previous
    names = list(it.problem.outputs)
    step, conv = it.step, it.convergence
    vaf_meas = it.measured.as_dict()["outputs"]
    vaf_pred = it.predicted.as_dict()["outputs"]
    record = {
        "index": it.index,
        "law": it.law,
        "label": LABELS.get(it.law, it.law),
        "previous": str(it.previous_dir),
        "response": str(it.response_file),
        "measured": {o: {"vaf": vaf_meas[o]["vaf"]["value"], "rms_error": vaf_meas[o]["rms_error"]["value"]}
                     for o in names},
        "predicted": {o: {"vaf": vaf_pred[o]["vaf"]["value"], "rms_error": vaf_pred[o]["rms_error"]["value"]}
                      for o in names},
        "consistency_vaf": [float(v) for v in it.consistency],
        "gain": {"reg": step.reg, "lam": step.lam, "band": list(step.band),
                 "note": "drive-change weight lam = reg g^2, g the peak gain of Q^(1/2) T (the loop u_ff -> y); "
                         "Q = diag(1/var r)"},
        "convergence": conv.as_dict(),
        "correction": it.correction.as_dict(),
        "acceptance_measured": it.measured.as_dict(),
        "acceptance_predicted": it.predicted.as_dict(),
        "solver": dict(step.solver),
        "drive_change_rms": np.sqrt(np.mean(np.asarray(step.du) ** 2, axis=0)).tolist(),
        "limits": _drive_limits(it),
    }
    return {
        "problem": prev.get("problem"),
        "outputs": names,
        "inputs": list(prev.get("inputs") or []),
        "units": prev.get("units"),
        "ts": it.problem.ts,
        "target": prev.get("target"),
        "controllers": {it.law: dict(prev["controllers"][it.law])},
        "design": {"laws": {it.law: dict(prev["design"]["laws"][it.law])}},
        "iteration": record,
        "provenance": {"problem_file": str(it.problem.path) if it.problem.path else None,
                       "problem_sha256": it.problem.file_hash, "versions": versions()},
    }


def _drive_limits(it: Iteration) -> dict:
    """The next drive against the actuator's stroke and velocity limits of ``[verify]`` (fractions of the limits
    per drive; the learning does not impose them: a fraction above 1 says the rig will clip the drive)."""
    ver = it.problem.verify
    u = np.asarray(it.step.u_next)
    out: dict = {}
    if ver.u_min is not None or ver.u_max is not None:
        lo = np.full(u.shape[1], np.inf) if ver.u_min is None else -np.asarray(ver.u_min, float)
        hi = np.full(u.shape[1], np.inf) if ver.u_max is None else np.asarray(ver.u_max, float)
        out["stroke_fraction"] = np.maximum(u.max(axis=0) / hi, -u.min(axis=0) / lo).tolist()
    if ver.rate_max is not None:
        rate = np.abs(np.diff(np.vstack([np.zeros((1, u.shape[1])), u]), axis=0)).max(axis=0) / it.problem.ts
        out["rate_fraction"] = (rate / np.asarray(ver.rate_max, float)).tolist()
    return out


def write_iteration(it: Iteration, out_dir: str | Path) -> dict:
    """Write the next drive (``drive.csv``, ``drive.tim``), the predicted response
    (``predicted_response.csv``), ``iteration.png`` and ``results.json`` into ``out_dir``."""
    from .io.drive import write_drive, write_signal_csv
    from .io.outdir import file_digests

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = iteration_dict(it)
    names = list(it.problem.outputs)
    units = list(it.symbolic.input_units) or [""] * it.u.shape[1]
    write_drive(out, np.asarray(it.step.u_next), names=d["inputs"], units=units, ts=it.problem.ts)
    write_signal_csv(out / "predicted_response.csv", np.asarray(it.step.y_pred), names=names, ts=it.problem.ts)
    r = np.asarray(it.target.r)
    plot_tracking(t=np.asarray(it.target.t), r=r, y=np.asarray(it.step.y_pred), names=names,
                  units=list(it.symbolic.output_units), vaf=[it.predicted.get("vaf", o).value for o in names],
                  path=out / "iteration.png",
                  title=f"{it.problem.name}: run {it.index + 1} predicted ({LABELS.get(it.law, it.law)} in the loop)")
    d["figures"] = {"predicted": "iteration.png"}
    d["drive"] = {"csv": "drive.csv", "rpc3": "drive.tim", "predicted": "predicted_response.csv",
                  "note": f"the feed-forward drive of run {it.index + 1} (drive units), played with the same law in "
                          f"the loop; predicted_response: the measured response of run {it.index} plus the model's "
                          f"response to the change"}
    d["files"] = file_digests(out)
    (out / "results.json").write_text(json.dumps(_jsonable(d), indent=2, allow_nan=False))
    return d


def iteration_text(it: Iteration) -> str:
    """What ``studio iterate`` prints: measured and predicted VAF per output, the convergence statement and
    the acceptance of the measured run and of the predicted next one."""
    names = list(it.problem.outputs)
    rows = [["output", f"run {it.index} measured VAF [%]", f"run {it.index + 1} predicted VAF [%]"]]
    for o in names:
        rows.append([o, f"{it.measured.get('vaf', o).value:.3f}", f"{it.predicted.get('vaf', o).value:.3f}"])
    body = _grid(rows)
    lines = [f"{it.problem.name}: learning update {it.index} with {LABELS.get(it.law, it.law)} in the loop "
             f"(the controller is unchanged)"]
    lines += body[:1] + ["-" * max(len(x) for x in body)] + body[1:]
    c = it.correction.as_dict()
    lines.append(f"learning band {it.step.band[0]:g}-{it.step.band[1]:g} Hz; model corrected from the run's FRF at "
                 f"{c['frequencies_used']} of {c['frequencies']} frequencies (coherence >= {c['coherence_min']:g})")
    lines.append("convergence: " + it.convergence.words())
    for key, what in (("stroke_fraction", "stroke"), ("rate_fraction", "velocity limit")):
        frac = _drive_limits(it).get(key)
        if frac is not None:
            worst = max(frac)
            lines.append(f"{'! ' if worst > 1 else ''}the next drive uses {worst:.0%} of the actuator's {what}"
                         + (" (the rig will clip it; the learning does not impose the limits)" if worst > 1 else ""))
    lines.append(f"\nacceptance of run {it.index} (measured):")
    lines.append(it.measured.table())
    lines.append(f"\nacceptance of run {it.index + 1} (predicted by the corrected model):")
    lines.append(it.predicted.table())
    return "\n".join(lines)
