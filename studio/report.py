"""Stage *report*: results.json, figures (PNG) and the printed VAF table.

Figures follow the paper's Figs 3-6: per controller, per output, target vs response and the error.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np

from .errors import OutputError
from .figures import LABELS, plot_tracking
from .paper import PAPER_VAF, is_paper_example

__all__ = ["results_dict", "write_results", "vaf_table", "headline", "versions"]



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


def results_dict(res) -> dict:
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
        "feedforward": {"method": res.drive.method, **_jsonable(res.drive.report)},
        "parameters": {"model": dict(res.problem.params_model), "system": dict(res.problem.params_system),
                       "box": {k: list(v) for k, v in res.problem.box.items()}},
        "paper_vaf": ({k: list(v) for k, v in PAPER_VAF.items()}
                      if is_paper_example(res.problem.outputs, res.model.input_names) else None),
        "provenance": {"problem_file": str(res.problem.path) if res.problem.path else None,
                       "problem_sha256": res.problem.file_hash, "versions": versions()},
    }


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


#: spectral radii within this of 1 are the invariant-zero mode z = 1 (marginal, not growing; README)
UNIT_TOL = 1e-9


def _certified(res, kind):
    """True/False where the run knows (the certified design, or a checked certificate beside it), else None."""
    d = res.design
    if d is not None and d.choices is not None and kind in d.choices:
        return bool(d.choices[kind]["certified"])
    cert = res.certificate
    if cert and cert.get("valid") and kind in (cert.get("controllers") or {}):
        c = cert["controllers"][kind]
        return c.get("rate") is not None or c.get("complement_rate") is not None
    return None


def headline(res) -> dict:
    """Per law the numbers a rig engineer judges it by: VAF per output on the ideal linear system, on the
    system with the rig effects of ``[verify]`` (noise, actuator limits, nonlinear terms), and the worst over
    the points of the parameter box with those effects; the largest closed-loop spectral radius over the box
    and how many points are unstable. Without a verification only the ideal system is known."""
    ver = res.verification
    out = {}
    for kind, met in res.metrics.items():
        row = {"ideal": list(met["vaf"]), "ideal_spectral_radius": met["spectral_radius"],
               "certified": None if kind == "ff" else _certified(res, kind)}
        if ver is not None and kind in ver.metrics:
            i_sys = ver.labels.index("system")
            w = ver.worst(kind)
            rho = np.asarray(ver.spectral_radius[kind])
            row |= {"rig": [float(v) for v in ver.metrics[kind].vaf[i_sys]], "worst": w["vaf"],
                    "worst_at": w["vaf_point_label"], "worst_spectral_radius": w["spectral_radius"],
                    "worst_spectral_radius_at": w["spectral_radius_point"],
                    "unstable_points": int(np.sum(rho > 1.0 + UNIT_TOL)), "points": len(ver.points),
                    "rig_effects": res.problem.verify.has_rig_effects}
        out[kind] = row
    return out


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


def vaf_table(res, *, paper: bool = True) -> str:
    """The table ``studio run`` prints: per law the VAF per output (%) on the ideal system, on the rig and
    the worst over the box, with the largest closed-loop spectral radius over the box; the paper's VAF only
    where the run measures the paper's outputs. Columns are sized to their content."""
    outs = list(res.problem.outputs)
    hl = headline(res)
    show_paper = paper and is_paper_example(outs, res.model.input_names)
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
                cells += [f"{row[key][j]:.3f}" if np.isfinite(row[key][j]) else "diverged" for _, key in groups]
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
                cells += [f"{row[key][j]:.3f}" if np.isfinite(row[key][j]) else "diverged" for _, key in groups]
                cells.append(_rho_text(rho, row.get("unstable_points", 0)) if j == 0 else "")
                cells.append(_cert_text(row.get("certified"), kind) if j == 0 else "")
                rows.append(cells)
        body = _grid(rows, right_from=2)
        lines += body[:1] + ["-" * max(len(x) for x in body)] + body[1:]
    for kind, row in hl.items():
        if row.get("unstable_points"):
            lines.append(f"! {LABELS.get(kind, kind)}: unstable at {row['unstable_points']} of {row['points']} points "
                         f"of the box (spectral radius up to {row['worst_spectral_radius']:.4f})")
    lines.append("target: " + _target_words(res.target.info) + (
        "; paper: Monsees & Scherpen's table, on their measured road (not available)" if show_paper else ""))
    lines.append("ideal: the linear system of [parameters.system]" + (
        "; rig: the same with the [verify] noise, actuator limits and nonlinear terms; worst: lowest VAF over the "
        "model, system and box points with those effects" if verified else ""))
    d = res.design
    if d is not None and d.choices is not None:
        for kind, ch in d.choices.items():
            lines.append(f"{LABELS.get(kind, kind)}: the certified design '{ch['name']}'"
                         + ("" if ch["certified"] else " (NOT certified over the box: no candidate was)"))
    for kind, met in res.metrics.items():
        mg = met.get("actuator_margin")
        if mg:
            f = (f"not even at {mg['f_anchor']:g} Hz" if mg["f_min"] is None
                 else f"from {mg['f_anchor']:g} Hz down to {mg['f_min']:.3g} Hz")
            z = "-".join(f"{x:g}" for x in mg["zetas"])
            k = "none" if mg["max_delay"] is None else f"up to {mg['max_delay']} sample(s)"
            lines.append(f"{LABELS.get(kind, kind)}: stable with a servo {f} (zeta {z}) and a delay {k}, at the "
                         f"{mg['points']} model, system and box-corner points (actuator margin)")
    lines.append("certified: stability over the whole box proven (yes/NO) by the design; 'not checked': run studio "
                 "certify (report.html then shows the checked certificate)")
    lines.append("VAF = (1 - var(y - r)/var(y)) x 100; |z| = 1 is the invariant zero z = 1 (marginal, not growing): "
                 "README.md, 'What the numbers mean'")
    return "\n".join(lines)


def _target_words(info) -> str:
    if info.get("source") == "iso8608":
        return (f"ISO 8608 class {info['road_class']} road at {info['speed']} m/s, {info['length']} s, seed "
                f"{info['seed']}, driven through the system")
    return f"target file {info.get('file')}"


def write_results(res, out_dir, *, report: bool = False) -> dict:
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
        jobs.append((plot_tracking, dict(t=np.asarray(res.target.t), r=np.asarray(res.target.r), y=np.asarray(sim.y),
                                         names=list(res.problem.outputs), units=units, vaf=res.metrics[kind]["vaf"],
                                         path=fp, title=f"{res.problem.name}: {LABELS.get(kind, kind)} on the system")))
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
    write_predicted(out, model=np.asarray(res.drive.y_d), system=np.asarray(res.simulations["ff"].y),
                    names=list(res.problem.outputs), ts=res.problem.ts)
    d["drive"] = {"csv": "drive.csv", "rpc3": "drive.tim", "predicted_model": "predicted_model.csv",
                  "predicted_system": "predicted_system.csv", "note": "the feed-forward drive u_ff (drive units); "
                  "predicted_*: the response of the design model and of the system to u_ff alone"}
    if res.identification is not None:  # design model identified from a record (studio.io.identification)
        from functools import partial

        from .figures import plot_validation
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
