"""The quarter car designed from a noise-run record (problems/quarter_car_identified.toml) against the
same design from the drawing (problems/quarter_car_paper.toml values) and from the exact system values.

Stated figures (measured on the committed record, 2 % sensor noise): identified order 4, D set to zero
(rms(D u)/rms(y) ~ 2e-4), validation VAF 99.96 % on both outputs, model FRF within 0.5 % of the true
system's peak. Tracking of the ISO 8608 target on the system, VAF % (velocity, acceleration):

    design model      ff                 smc               smc_de            smc_seo
    identified        99.9993  99.9997   100.000 100.000   100.000 100.000   100.000 100.000
    drawing (model)   64.73    54.42     99.991  99.962    100.000  99.969    99.9999 99.742
    exact system      100.000 100.000    100.000 100.000   100.000 100.000   100.000 100.000

so the design from data tracks within 0.001 % of the design from the exact system values and at least
as well as the design from the drawing, for every controller.
"""

import importlib.util
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from studio.cli import main
from studio.errors import ProblemError, TargetError
from studio.frf import frf_of_model
from studio.io.identification import load_model, read_record
from studio.pipeline import identification_of, plant_of, plants_of, run
from studio.problem import load_problem, parse_problem
from studio.structure import canonical_form

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "quarter_car_identified.toml"
RECORD = ROOT / "problems" / "quarter_car_record.csv"
VALIDATION = ROOT / "problems" / "quarter_car_validation.csv"
OUTPUTS = ["body_velocity", "body_acceleration"]


def variant(kind):
    """The identified problem, or the same problem designed on the drawing or on the exact system values."""
    data = tomllib.loads(PROBLEM.read_text())
    if kind != "identified":
        del data["plant"]["identify"]
        del data["identification"]
    if kind == "exact":
        data["parameters"]["model"] = dict(data["parameters"]["system"])
        del data["parameters"]["box"]
    return parse_problem(data, path=PROBLEM)


@pytest.fixture(scope="module")
def results():
    return {kind: run(variant(kind)) for kind in ("identified", "drawing", "exact")}


def test_record_is_regenerated_by_its_script():
    spec = importlib.util.spec_from_file_location("make_qc", ROOT / "problems" / "make_quarter_car_record.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for path, (length, seed) in ((RECORD, mod.RECORDS[RECORD.name]), (VALIDATION, mod.RECORDS[VALIDATION.name])):
        t, u, y = mod.make_record(length, seed)
        t_f, u_f, y_f, ts = read_record(path, inputs=["x_0"], outputs=OUTPUTS, ts=0.005)
        assert ts == 0.005 and t_f.size == t.size
        np.testing.assert_allclose(u_f, u, rtol=1e-7, atol=0)
        np.testing.assert_allclose(y_f, y, rtol=1e-7, atol=1e-12)
    assert RECORD.stat().st_size + VALIDATION.stat().st_size < 3e6


def test_identified_quarter_car_model():
    problem = load_problem(PROBLEM)
    ident = identification_of(problem, plant_of(problem))
    plant, model, val = ident.plant, ident.model, ident.validation
    assert model.order == 4 and model.order_selected == "gap"
    assert model.feedthrough == "zero" and np.all(model.d_ratio < 1e-3) and not np.any(plant.D)
    assert np.all(val.vaf >= 99.9), val.vaf
    assert np.all(model.fit_vaf >= 99.9)
    system = plants_of(problem, plant_of(problem))[1]
    f = np.linspace(0.0, 100.0, 801)
    Ht = frf_of_model(system.A, system.B, system.C, system.D, ts=0.005, freqs=f)
    err = np.abs(model.frf(f) - Ht).max(axis=0) / np.abs(Ht).max(axis=0)
    assert np.all(err < 5e-3), err
    # H(1) = 0 imposed: z = 1 is an invariant zero, so the canonical form has the same blocks as the drawing
    assert np.abs(model.frf([0.0])).max() < 1e-10 * np.abs(Ht).max()
    cf_id = canonical_form(plant.A, plant.B, plant.C)
    cf_true = canonical_form(system.A, system.B, system.C)
    assert cf_id.sizes == cf_true.sizes == (1, 1, 1, 1)
    np.testing.assert_allclose(cf_id.zeros, [1.0], atol=1e-8)
    # the pipeline's design model is the identified plant (identified once, carried by the results)
    res = run(problem)
    np.testing.assert_array_equal(res.model.A, plant.A)
    assert res.identification is not None and res.identification.model.order == model.order


def test_design_from_data_tracks_like_design_from_exact_model(results):
    ident, drawing, exact = (results[k].metrics for k in ("identified", "drawing", "exact"))
    assert results["identified"].model.method == "identified"
    assert set(ident) == {"ff", "smc", "smc_de", "smc_seo"}
    for kind in ident:
        v_id, v_dr, v_ex = (np.array(m[kind]["vaf"]) for m in (ident, drawing, exact))
        assert np.all(np.abs(v_id - v_ex) <= 0.01), (kind, v_id, v_ex)
        assert np.all(v_id >= v_dr - 0.001), (kind, v_id, v_dr)
        assert np.all(v_id >= 99.99), (kind, v_id)
    # feed-forward alone shows the model quality: data 99.999 %, drawing < 70 %
    assert np.all(np.array(drawing["ff"]["vaf"]) < 70.0)
    rms_r = np.sqrt(np.mean(np.asarray(results["identified"].target.r) ** 2, axis=0))
    assert np.all(np.array(ident["smc_de"]["rms_error"]) < 1e-3 * rms_r)


def test_cli_identify_writes_model_fragment_and_figure(tmp_path, capsys):
    out = tmp_path / "id"
    rc = main(["identify", str(RECORD), "--inputs", "x_0", "--outputs", "body_velocity,body_acceleration",
               "--ts", "0.005", "--out", str(out), "--validate", str(VALIDATION), "--blocking-zero", "1"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "identified order 4" in text and "validation VAF" in text
    with np.load(out / "model.npz") as z:
        assert {"A", "B", "C", "D", "Ts"} <= set(z.files) and float(z["Ts"]) == 0.005
        assert z["A"].shape == (4, 4) and z["B"].shape == (4, 1) and z["C"].shape == (2, 4)
        assert not np.any(z["D"])
    frag = tomllib.loads((out / "plant.toml").read_text())
    np.testing.assert_allclose(frag["plant"]["discrete"]["A"], load_model(out / "model.npz").A, rtol=1e-15)
    info = json.loads((out / "identification.json").read_text())
    assert info["order"] == 4 and min(info["validation_vaf"]) > 99.9
    assert (out / "validation.png").stat().st_size > 20_000


def test_cli_identify_bad_column_is_a_clear_error(tmp_path, capsys):
    rc = main(["identify", str(RECORD), "--inputs", "x_0", "--outputs", "body_vel", "--out", str(tmp_path)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "missing column(s) ['body_vel']" in err and "Traceback" not in err


def test_cli_run_on_identified_problem(tmp_path, capsys):
    rc = main(["run", str(PROBLEM), "--out", str(tmp_path)])
    assert rc == 0
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["problem"] == "quarter_car_identified"
    assert min(res["controllers"]["smc_de"]["vaf"]) > 99.99
    ident = res["identification"]
    assert ident["order"] == 4 and min(ident["validation_vaf"]) > 99.9 and max(ident["frf_error_vs_true"]) < 5e-3
    assert (tmp_path / "identification" / "validation.png").is_file()


@pytest.mark.parametrize(
    "edit, exc, match",
    [
        (lambda d: d["plant"].__setitem__("identify", "no_such_record.csv"), TargetError, "does not exist"),
        (lambda d: d["plant"].__setitem__("ts", 0.01), TargetError, "differs from ts"),
        (lambda d: d["identification"].__setitem__("orders", 4), ProblemError, "allowed keys"),
        (lambda d: d["identification"].__setitem__("horizon", 5000), ProblemError, "too few"),
        (lambda d: d["identification"].__setitem__("order", "four"), ProblemError, "must be an integer"),
    ],
    ids=["missing record", "wrong ts", "unknown key", "horizon too long", "order type"],
)
def test_problem_identify_errors(edit, exc, match):
    data = tomllib.loads(PROBLEM.read_text())
    edit(data)
    with pytest.raises(exc, match=match):
        problem = parse_problem(data, path=PROBLEM)
        identification_of(problem, plant_of(problem))


def test_cli_identify_resamples_a_1khz_record_to_ts(tmp_path, capsys):
    """One noise run of the quarter-car system simulated at 1 kHz (drive low-passed below 40 Hz, so that the
    run sampled at 200 Hz is the same signal): the 1 kHz record identified with --ts 0.005 is resampled
    (scipy.signal.resample_poly) and gives the model identified from every 5th sample of the run. The two
    FRFs agree on 0..40 Hz, the band the drive excites, to 1e-4 of the peak: measured 2.8e-6 (velocity) and
    1.7e-6 (acceleration), what the resampling filter's passband ripple and the end padding leave on a
    noise-free run; a record not resampled (a model at 1 ms) or resampled without the anti-aliasing filter
    differs by far more (the model's ts is checked too)."""
    from scipy.signal import butter, sosfiltfilt

    from studio.discretize import discretize
    from studio.lti import lsim
    from studio.paper import TABLE1_SYSTEM
    from studio.plant import quarter_car

    fine = discretize(quarter_car(outputs=OUTPUTS), dict(TABLE1_SYSTEM), 0.001)
    rng = np.random.default_rng(7)
    N = 40_000  # 40 s at 1 kHz
    u = sosfiltfilt(butter(8, 40.0, fs=1000.0, output="sos"), 0.002 * rng.standard_normal(N))[:, None]
    y, _ = lsim(fine.A, fine.B, fine.C, fine.D, u)
    t = np.arange(N) * 0.001

    def write(path, k):  # as a lab exports it: units in the header, a column not read
        rows = (f"{a:.6f},{1e3 * b:.10e},21.5,{c:.10e},{d:.10e}"
                for a, b, c, d in zip(t[::k], u[::k, 0], y[::k, 0], y[::k, 1]))
        path.write_text("t [s],x_0 [mm],temperature," + ",".join(OUTPUTS) + "\n" + "\n".join(rows) + "\n")

    write(tmp_path / "run_1khz.csv", 1)
    write(tmp_path / "run_200hz.csv", 5)
    models = {}
    for name in ("run_1khz", "run_200hz"):
        rc = main(["identify", str(tmp_path / f"{name}.csv"), "--inputs", "x_0", "--outputs", ",".join(OUTPUTS),
                   "--ts", "0.005", "--order", "4", "--blocking-zero", "1", "--out", str(tmp_path / name)])
        assert rc == 0
        err = capsys.readouterr().err
        info = json.loads((tmp_path / name / "identification.json").read_text())
        assert "column 'x_0' converted from mm to m" in err and "ignored column(s) temperature" in err
        resampled = [n for n in info["record_notes"] if "resampled" in n]
        assert (f"  ... {resampled[0]}" in err and "from 1000 Hz to 200 Hz" in resampled[0]) if name == "run_1khz" \
            else not resampled
        assert all(f"  ... {n}" in err for n in info["record_notes"])
        models[name] = load_model(tmp_path / name / "model.npz")
        assert models[name].ts == 0.005
    f = np.linspace(0.0, 40.0, 401)
    H_fast, H_slow = models["run_1khz"].frf(f), models["run_200hz"].frf(f)
    peak = np.abs(H_slow).max(axis=0)
    diff = np.abs(H_fast - H_slow).max(axis=0) / peak
    assert np.all(diff < 1e-4), diff
    # --quiet silences the notes, the JSON keeps them
    rc = main(["identify", str(tmp_path / "run_1khz.csv"), "--inputs", "x_0", "--outputs", ",".join(OUTPUTS),
               "--ts", "0.005", "--order", "4", "--out", str(tmp_path / "quiet"), "--quiet"])
    assert rc == 0 and capsys.readouterr().err == ""
    assert any("resampled" in n for n in json.loads((tmp_path / "quiet" / "identification.json").read_text())
               ["record_notes"])
