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

__all__ = ["results_dict", "write_results", "vaf_table", "versions"]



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
    }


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


def vaf_table(res, *, paper: bool = True) -> str:
    """A text table of VAF per output beside the paper's (only where the run measures the paper's outputs)."""
    outs = list(res.problem.outputs)
    show_paper = paper and is_paper_example(outs, res.model.input_names)
    head = f"{'controller':40s}" + "".join(f"{'VAF ' + o:>24s}" for o in outs)
    if show_paper:
        head += f"{'paper ' + outs[0][:10]:>20s}{'paper ' + outs[1][:10]:>20s}"
    head += f"{'rho(system)':>13s}"
    lines = [head, "-" * len(head)]
    for kind, met in res.metrics.items():
        row = f"{LABELS.get(kind, kind):40s}" + "".join(f"{v:24.3f}" for v in met["vaf"])
        if show_paper:
            pv = PAPER_VAF.get(kind, (float("nan"),) * 2)
            row += f"{pv[0]:20.1f}{pv[1]:20.1f}"
        row += f"{met['spectral_radius']:13.6f}"
        lines.append(row)
    if show_paper:
        lines.append("(paper: measured road target; here: " + _target_words(res.target.info) + ")")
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
    for kind, sim in res.simulations.items():
        fp = out / f"tracking_{kind}.png"
        plot_tracking(np.asarray(res.target.t), np.asarray(res.target.r), np.asarray(sim.y),
                      names=list(res.problem.outputs), units=units, vaf=res.metrics[kind]["vaf"], path=fp,
                      title=f"{res.problem.name}: {LABELS.get(kind, kind)} on the system")
        figs[kind] = fp.name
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
        if res.verification is None or res.baseline is None:
            raise OutputError("report.html needs the box verification and the baseline: run the pipeline with "
                              "verify=True, baseline=True")
        from .html import write_report

        d.update(write_report(res, out))
    from .io.outdir import file_digests

    d["files"] = file_digests(out)  # every file of the run with its SHA-256; results.json is written last
    (out / "results.json").write_text(json.dumps(_jsonable(d), indent=2, allow_nan=False))
    return d
