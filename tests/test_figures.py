"""Figures for many outputs and numbers with a reference (issue 23, items 5 and 6).

* every PNG a run of the 7-output four-poster writes has a page-sized shape: width / height within [1/3, 3]
  and at most ~1300 px wide, so report.html (content up to ~1150 px wide) shows each panel row at least
  200 px high (the error-PSD and baseline figures were 4200 x 380 px, seven panels in a row, ~107 px high);
* the points of the box without a VAF (loop unstable, run diverged) are counted on the panel's edge, never
  drawn as a value (they were drawn at 100 - VAF = 1e6);
* the identification figure labels |H| and its time plots in the signals' units (was ``[-/-]``);
* the report's columns say what each error figure is relative to.
"""

from __future__ import annotations

import re
import struct
import tomllib
import types
import warnings
from pathlib import Path

import numpy as np
import pytest

from studio import figures
from studio.cli import main
from studio.figures import (
    GRID_COLUMNS,
    box_data,
    box_marks,
    plot_baseline,
    plot_box,
    plot_error_psd,
    plot_sweep,
    plot_tracking,
    validation_labels,
)
from studio.plant import builder_signal_unit

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


def _png_size(path) -> tuple[int, int]:
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def _page_width() -> int:
    """The widest an image is shown on report.html: the body's max-width less its padding (1em each side)."""
    from studio.html import _CSS

    body = re.search(r"body\{[^}]*max-width:(\d+)px", _CSS)
    return int(body.group(1)) - 32


def _check_shape(path, *, rows=1):
    w, h = _png_size(path)
    assert 1 / 3 <= w / h <= 3, (path.name, w, h)
    assert w <= 1320, (path.name, w)
    shown = h * min(1.0, _page_width() / w)  # the height report.html shows it at
    assert shown / rows >= 200, (path.name, w, h, rows)
    return w, h


def _toml(value) -> str:
    import json

    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _dump(data: dict, prefix: str = "") -> str:
    scal = [f"{k} = {_toml(v)}" for k, v in data.items() if not isinstance(v, dict)]
    out = ([f"[{prefix}]"] if prefix and scal else []) + scal
    for k, v in data.items():
        if isinstance(v, dict):
            out.append(_dump(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def four_poster(tmp_path_factory):
    """``studio run`` of the four-poster (7 outputs, 4 drives) with a 4 s target, 3 random box points and
    two baseline iterations: the shipped problem's figures, faster."""
    tmp = tmp_path_factory.mktemp("four_poster")
    data = tomllib.loads((PROBLEMS / "full_car_four_poster.toml").read_text())
    data["target"].update(length=4.0, taper=0.5)
    data["verify"] = {"points": ["random"], "samples": 3}
    data["baseline"] = {"iterations": 2, "ident_seconds": 30.0}
    path = tmp / "fp.toml"
    path.write_text(_dump(data))
    out = tmp / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    return out


def test_every_figure_of_a_seven_output_run_fits_a_page(four_poster):
    pngs = sorted(four_poster.glob("*.png"))
    names = {p.name for p in pngs}
    assert {"report_error_psd.png", "report_baseline.png", "report_box.png", "report_target.png"} <= names
    assert len(pngs) >= 8  # and one tracking figure per law
    grid_rows = -(-7 // GRID_COLUMNS)
    for p in pngs:
        rows = {"report_error_psd.png": grid_rows, "report_baseline.png": grid_rows,
                "report_box.png": -(-8 // GRID_COLUMNS)}.get(p.name, 1)
        _check_shape(p, rows=rows)
    # the panels of the grid figures keep one size: the error PSD figure of 7 outputs is 3 rows of 3
    w, h = _png_size(four_poster / "report_error_psd.png")
    assert (w, h) == _png_size(four_poster / "report_box.png")  # 8 panels: also 3 rows of 3
    assert w < 1300 and h > 900  # was 4200 x 380
    page = (four_poster / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 4


def test_the_report_columns_say_what_they_are_relative_to(four_poster):
    page = (four_poster / "report.html").read_text()
    assert "PSD err" not in page and "rel. RMS err" not in page
    assert "error PSD / target PSD in 0.5-50 Hz, heave_velocity [dB]" in page
    assert "RMS err / RMS target heave_velocity [-]" in page
    assert "10 log10 of the error&#39;s band power" in page and "lower is better" in page
    import json

    d = json.loads((four_poster / "results.json").read_text())
    ff, seo = d["comfort"]["ff"], d["comfort"]["smc_seo"]
    # the dB figure is the relative band error in dB: it ranks the laws as the band error does
    for m in (ff, seo):
        np.testing.assert_allclose(m["psd_error_db"], 20 * np.log10(m["relative_band_error"]), rtol=1e-9)
    assert all(a > b + 10 for a, b in zip(ff["psd_error_db"], seo["psd_error_db"]))  # VAF 85-95 % vs 99.9 %


@pytest.mark.parametrize("p", [1, 2, 3, 4, 7, 10])
def test_grid_figures_keep_their_panel_size_for_any_number_of_outputs(tmp_path, p):
    rng = np.random.default_rng(p)
    ts, N = 0.005, 2000
    r = np.cumsum(rng.standard_normal((N, p)), axis=0) * 1e-2
    ys = {"ff": r + 1e-3 * rng.standard_normal((N, p)), "smc": r + 1e-4 * rng.standard_normal((N, p))}
    names = [f"o{j}" for j in range(p)]
    rows = -(-p // GRID_COLUMNS)
    plot_error_psd(r, ys, ts, names=names, units=["m/s"] * p, band=(0.5, 40.0), path=tmp_path / "psd.png")
    plot_baseline(100 - np.logspace(1, -1, 4)[:, None] * np.ones(p), {"ff": [80.0] * p, "smc": [99.0] * p},
                  names=names, title="a title long enough to need wrapping when the figure is one panel wide " * 2,
                  path=tmp_path / "baseline.png")
    plot_tracking(np.arange(N) * ts, r, ys["smc"], names=names, units=["m/s"] * p, title="t",
                  vaf=[99.0] * p, path=tmp_path / "tracking.png")
    for name in ("psd.png", "baseline.png"):
        w, h = _check_shape(tmp_path / name, rows=rows)
        pw, ph = figures.PANEL_SIZE
        assert w == pytest.approx(100 * (1.0 + min(p, GRID_COLUMNS) * pw + (min(p, GRID_COLUMNS) - 1) * 0.85), abs=2)
    _check_shape(tmp_path / "tracking.png", rows=p)


def _fake_verification(S=12, p=2):
    """A verification-like value (the fields plot_box reads): ff fine, smc diverged at 2 points of output 1,
    smc_seo unstable at 3 points (their VAF arrays hold what such runs leave: -inf, NaN)."""
    rng = np.random.default_rng(0)
    vaf = {"ff": 85 + rng.random((S, p)), "smc": 99 + 0.9 * rng.random((S, p)),
           "smc_seo": 99.9 + 0.09 * rng.random((S, p))}
    vaf["smc"][[2, 5], 1] = -np.inf
    vaf["smc_seo"][:3] = np.nan
    unstable = {"ff": np.zeros(S, bool), "smc": np.zeros(S, bool), "smc_seo": np.arange(S) < 3}
    return types.SimpleNamespace(
        metrics={k: types.SimpleNamespace(vaf=v) for k, v in vaf.items()}, unstable=lambda k: unstable[k],
        points=[{}] * S, output_names=[f"o{j}" for j in range(p)],
        spectral_radius={k: 0.99 + 0.02 * unstable[k] for k in vaf})


def test_box_draws_points_without_a_vaf_as_such(tmp_path):
    ver = _fake_verification()
    assert box_marks(ver, 0) == [(3, "3 UNSTABLE")]
    assert box_marks(ver, 1) == [(2, "2 diverged"), (3, "3 UNSTABLE")]
    for j in range(2):
        data = box_data(ver, j)
        assert all(np.all(np.isfinite(d)) and np.all(d <= 100) for d in data)  # no fake 1e6
        assert [d.size for d in data] == [12, 12 - 2 * j, 9]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot_box(ver, tmp_path / "box.png")
    _check_shape(tmp_path / "box.png")


def test_sweep_draws_unstable_designs_without_a_bar(tmp_path):
    rows = [{"design_id": d, "radius": rad, "phi": None, "kind": k, "vaf_a": v, "vaf_b": v}
            for d, rad in ((0, None), (1, 0.9)) for k, v in (("smc", 99.0 if d == 0 else None), ("ff", 85.0))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot_sweep(rows, tmp_path / "sweep.png", outputs=["a", "b"])
    _check_shape(tmp_path / "sweep.png")


def test_the_identification_figure_has_units():
    val = types.SimpleNamespace(output_names=("body_velocity", "body_acceleration"), input_names=("x_0",))
    frf, time = validation_labels(val, ["m/s", "m/s^2"], ["m"])
    assert frf == [["|H| [(m/s)/m]"], ["|H| [(m/s^2)/m]"]]
    assert time == ["body_velocity [m/s]", "body_acceleration [m/s^2]"]
    frf, time = validation_labels(val)  # units not known: says so, never [-/-]
    assert all("-/-" not in lab and "record's unit" in lab for row in frf for lab in row)
    assert time == ["body_velocity [record's unit]", "body_acceleration [record's unit]"]
    # studio identify reads the units off builder-named signals
    assert [builder_signal_unit(n) for n in ("body_velocity", "body_acceleration", "x_0", "x_0fl", "pitch_rate",
                                             "roll_acceleration", "suspension_deflection_f", "force_1")] == [
        "m/s", "m/s^2", "m", "m", "rad/s", "rad/s^2", "m", None]
