"""A law unstable at a point shows no VAF there (issue: a loop that grows on the system showed one).

Three problems built in tmp_path from the shipped files: the paper's quarter car with the system's masses
+1.0176 % at Ts = 2 ms (the observer law's loop on the system has spectral radius 1.000934, its record stays
finite over the target and its VAF would read 99.9998 / 96.9), a 6-state matrix plant (the quarter car behind
a 30 Hz servo actuator, ``design = "given"``) on which every law diverges until the record overflows, and the
paper problem itself (stable, z = 1 modes of radius 1 to rounding) whose numbers are unchanged.
"""

from __future__ import annotations

import json
import re
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from studio import metrics, pipeline
from studio.cli import main
from studio.figures import box_labels, plot_tracking, tracking_titles
from studio.loop import closed_loop
from studio.problem import load_problem
from studio.verify import is_unstable, unstable_words

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
SEO = "SMC + state-error observer (23)-(24)"


def _toml(value) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _dump(data: dict, prefix: str = "") -> str:
    """Minimal TOML writer for the problem files (tables, scalars, arrays)."""
    scal = [f"{k} = {_toml(v)}" for k, v in data.items() if not isinstance(v, dict)]
    out = ([f"[{prefix}]"] if prefix and scal else []) + scal
    for k, v in data.items():
        if isinstance(v, dict):
            out.append(_dump(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out) + "\n"


def _write(tmp_path, name, data) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(_dump(data))
    return path


def _short(data, *, length):
    data["target"].update(length=length, taper=0.5)
    data["verify"] = {"points": ["random"], "samples": 3}
    return data


@pytest.fixture(scope="module")
def grown(tmp_path_factory):
    """The paper's quarter car, system masses +1.0176 %, Ts = 2 ms: smc_seo has radius 1.000934 on the system."""
    tmp = tmp_path_factory.mktemp("grown")
    data = tomllib.loads((PROBLEMS / "quarter_car_paper.toml").read_text())
    data["plant"]["ts"] = 0.002
    data["parameters"]["system"].update(m_c=303.05, m_w=30.305)
    data["parameters"]["box"]["m_c"] = [200.0, 303.05]
    path = _write(tmp, "grown", _short(data, length=6.0))
    return path, tmp / "out"


@pytest.fixture(scope="module")
def servo(tmp_path_factory):
    """The quarter car behind a servo actuator (x_a'' = w^2 (u - x_a) - 2 zeta w x_a', 30 Hz, zeta 0.7)."""
    tmp = tmp_path_factory.mktemp("servo")
    data = tomllib.loads((PROBLEMS / "quarter_car_matrices.toml").read_text())
    w = 2 * np.pi * 30.0
    data["problem"]["name"] = "quarter_car_servo"
    data["plant"].update(
        states=["x_c", "x_w", "xdot_c", "xdot_w", "x_a", "xdot_a"], inputs=["u"],
        A=[[0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0],
           ["-c_c/m_c", "c_c/m_c", "-d_c/m_c", "d_c/m_c", 0, 0],
           ["c_c/m_w", "-(c_c + c_w)/m_w", "d_c/m_w", "-d_c/m_w", "c_w/m_w", 0],
           [0, 0, 0, 0, 0, 1], [0, 0, 0, 0, -w * w, -2 * 0.7 * w]],
        B=[[0], [0], [0], [0], [0], [w * w]],
        C=[[0, 0, 1, 0, 0, 0], ["-c_c/m_c", "c_c/m_c", "-d_c/m_c", "d_c/m_c", 0, 0]])
    data["controller"]["design"] = "given"
    data["controller"]["surface"] = {"radius": "auto"}
    path = _write(tmp, "servo", _short(data, length=5.0))
    return path, tmp / "out"


@pytest.fixture(scope="module")
def diverging(tmp_path_factory):
    """The paper's quarter car with the system at the box corner where the observer law's loop has spectral
    radius 1.5215: its run on the system overflows (1.52^800 over the 4 s record)."""
    tmp = tmp_path_factory.mktemp("diverging")
    data = tomllib.loads((PROBLEMS / "quarter_car_paper.toml").read_text())
    data["parameters"]["system"].update(m_c=200.0, m_w=30.0, c_c=9000.0, c_w=22000.0, d_c=1200.0)
    path = _write(tmp, "diverging", _short(data, length=4.0))
    return path, tmp / "out"


def _run_cli(path, out, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning of an overflowing run reaches the user
        rc = main(["run", str(path), "--out", str(out), "--quiet"])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _row(table: str, label: str) -> str:
    return next(line for line in table.splitlines() if line.startswith(label))


def test_the_tolerance_separates_the_z1_mode_from_growth():
    assert not is_unstable(1.0 + 2.2e-15) and not is_unstable(1.0) and not is_unstable(0.5)
    assert is_unstable(1.00095) and is_unstable(1.0 + 1e-8) and is_unstable(float("nan"))
    assert list(is_unstable(np.array([1.0, 1.00095]))) == [False, True]
    assert unstable_words(1.000933756) == "UNSTABLE (spectral radius 1.000934)"
    assert unstable_words(1.0 + 3e-8) == "UNSTABLE (spectral radius 1.00000003)"


def test_a_law_growing_on_the_system_reads_unstable_everywhere(grown, capsys):
    path, out = grown
    rc, text, err = _run_cli(path, out, capsys)
    assert rc == 0, err
    # the radius, two ways: eigenvalues of the loop of studio.loop and the growth of the simulated state
    problem = load_problem(path)
    sp = pipeline.plant_of(problem)
    model, system = pipeline.plants_of(problem, sp)
    K = pipeline.design_of(problem, model).controllers["smc_seo"]
    rho = float(np.abs(np.linalg.eigvals(closed_loop(system.A, system.B, system.C, K).A)).max())
    assert 1.0009 < rho < 1.00097
    row = _row(text, SEO)
    assert row.count("UNSTABLE |z|=") == 4 and row.count("UNSTABLE |z|=1.000934") >= 2, row  # ideal and worst
    assert f"! {SEO}: UNSTABLE (spectral radius 1.000934) on the system" in text
    d = json.loads((out / "results.json").read_text())
    hl = d["headline"]["smc_seo"]
    assert hl["ideal"] is None and hl["rig"] is None and hl["worst"] is None
    assert hl["ideal_why_null"].startswith("UNSTABLE (spectral radius 1.000934) on the system")
    assert "UNSTABLE" in hl["worst_why_null"] and hl["unstable_points"] >= 1
    assert d["controllers"]["smc_seo"]["vaf"] == [None, None] and d["controllers"]["smc_seo"]["unstable"] is True
    assert d["verification"]["worst"]["smc_seo"]["vaf"] == [None, None]
    assert d["baseline"]["comparison"]["smc_seo"]["controller_vaf"] is None and "smc_seo" not in d["comfort"]
    assert d["baseline"]["comparison"]["smc_seo"]["unstable"].startswith("UNSTABLE (spectral radius 1.000934)")
    # the stable laws keep their numbers
    assert all(isinstance(v, float) for v in d["headline"]["smc"]["ideal"])
    page = (out / "report.html").read_text()
    vaf_rows = re.findall(r"<tr><td class=\"l\">" + re.escape(SEO) + r"</td>(.*?)</tr>", page)
    assert len(vaf_rows) >= 4  # design, VAF, comfort, baseline, box, ...
    vaf_row = next(r for r in vaf_rows if "UNSTABLE (spectral radius 1.000934)" in r)
    assert "99.99" not in vaf_row and "96.9" not in vaf_row
    assert "closed loop UNSTABLE (spectral radius" in page
    # the figures: the tracking titles of the run's own data, the box plot's labels
    res = pipeline.run(problem, verify=True)
    met = res.metrics["smc_seo"]
    titles = tracking_titles(met["vaf"], unstable_words(met["spectral_radius"]))
    assert titles == ["UNSTABLE (spectral radius 1.000934): no VAF"] * 2
    assert not any(re.search(r"VAF \d", t) for t in titles)
    assert any(lab.startswith("smc_seo\nUNSTABLE\nat ") for lab in box_labels(res.verification))
    assert not any("UNSTABLE" in lab for lab in box_labels(res.verification) if lab.startswith("smc\n") or lab == "smc")


def test_a_diverging_loop_is_reported_not_blamed_on_the_signal(diverging, capsys):
    path, out = diverging
    rc, text, err = _run_cli(path, out, capsys)
    assert rc == 0, err
    assert "clean the signal" not in text + err and "RuntimeWarning" not in err and "Traceback" not in err
    for label in ("direct linear SMC (19)", "SMC + disturbance estimator (22)"):
        assert "UNSTABLE" not in _row(text, label)
    row = _row(text, SEO)
    assert row.count("UNSTABLE |z|=") == 4, row
    d = json.loads((out / "results.json").read_text())
    hl = d["headline"]["smc_seo"]
    assert hl["ideal"] is None and hl["ideal_spectral_radius"] > 1.5 and "UNSTABLE" in hl["ideal_why_null"]
    # the record really overflowed (the case the message came from), and its figure draws without warnings
    res = pipeline.run(load_problem(path))
    sim = res.simulations["smc_seo"]
    y = np.asarray(sim.y)
    assert not (np.isfinite(y) & (np.abs(np.nan_to_num(y)) < 1e100)).all()  # beyond the verifier's divergence bound
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot_tracking(np.asarray(res.target.t), np.asarray(res.target.r), np.asarray(sim.y), names=["a", "b"],
                      units=["", ""], title="t", vaf=res.metrics["smc_seo"]["vaf"],
                      unstable=unstable_words(res.metrics["smc_seo"]["spectral_radius"]), path=out.parent / "t.png")


def test_a_servo_plant_measured_at_the_body_only_is_refused_with_the_reason(servo, capsys):
    """The 6-state servo plant with design = 'given' ran into NaN and "clean the signal first" after a screen of
    RuntimeWarnings; no sliding surface exists there (the sampling zeros of the body outputs behind a 30 Hz
    servo, studio.smc, "The actuator"): a design that cannot be met, said before any run, nothing written."""
    path, out = servo
    rc, text, err = _run_cli(path, out, capsys)
    assert rc == 3, err
    assert "no sliding surface has its movable sliding eigenvalues inside the unit circle" in err
    assert "clean the signal" not in text + err and "Traceback" not in err and "RuntimeWarning" not in err
    assert not out.exists()


def test_a_stable_problem_is_unchanged(tmp_path, capsys):
    data = tomllib.loads((PROBLEMS / "quarter_car_paper.toml").read_text())
    path = _write(tmp_path, "paper", _short(data, length=4.0))
    rc, text, err = _run_cli(path, tmp_path / "out", capsys)
    assert rc == 0, err
    assert "UNSTABLE" not in text
    d = json.loads((tmp_path / "out" / "results.json").read_text())
    res = pipeline.run(load_problem(path))
    r = np.asarray(res.target.r)
    for kind, sim in res.simulations.items():
        rho = res.metrics[kind]["spectral_radius"]
        assert not is_unstable(rho)  # the z = 1 modes of smc_de / smc_seo are radius 1 to rounding
        direct = metrics.vaf(np.asarray(sim.y), r)
        assert np.allclose(d["headline"][kind]["ideal"], direct, rtol=0, atol=1e-12)
        assert "why_no_vaf" not in res.metrics[kind] and res.metrics[kind]["unstable"] is False
    assert tracking_titles(d["headline"]["smc"]["ideal"]) == [f"VAF {v:.3f} %" for v in d["headline"]["smc"]["ideal"]]
