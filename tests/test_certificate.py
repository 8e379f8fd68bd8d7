"""The certificate file and its solver-free checker (studio.certificate, studio certify / check)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from studio.certificate import Certificate, digest, issue, load
from studio.errors import CertificateError
from studio.pipeline import check

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "quarter_car_paper.toml"


@pytest.fixture(scope="module")
def cert_path(tmp_path_factory):
    from studio.pipeline import certify as certify_problem
    from studio.problem import load_problem

    cert = certify_problem(load_problem(PROBLEM), kinds=["smc", "smc_de"])
    return Certificate(cert).to_json(tmp_path_factory.mktemp("cert") / "certificate.json")


@pytest.fixture(scope="module")
def synth_path(tmp_path_factory):
    """`studio certify --synthesize` through the command line (direct law only, to stay fast)."""
    from studio.cli import main

    out = tmp_path_factory.mktemp("synth")
    assert main(["certify", str(PROBLEM), "--out", str(out), "--kinds", "smc", "--synthesize"]) == 0
    return out / "certificate.json"


def test_certificate_schema_and_honesty(cert_path):
    data = load(cert_path)
    assert data["problem"] == "quarter_car_paper"
    for kind in ("smc", "smc_de"):
        e = data["controllers"][kind]
        assert {"strict", "rate", "gamma", "argument"} <= set(e)
        assert isinstance(e["strict"], bool)
        for p in e["proofs"]:
            assert p["solver"]["status"] == "optimal"
            assert p["P"] and p["matrices"] and p["remainder"]["entries"] and p["multipliers"]["ell"]
    smc = data["controllers"]["smc"]
    assert smc["strict"] and 0 < smc["rate"] < 1 and smc["gamma"] >= 1  # the whole box, strictly
    de = data["controllers"]["smc_de"]
    # z = 1 meets the estimator's integrator: no strict margin, and the certificate says so
    assert de["strict"] is False and de["rate"] is None
    assert "z = 1" in de["unit_circle_mode"] and "Remedy" in de["unit_circle_mode"]
    # Φ = 0: the φ-hull of the box has unstable (non-physical) corners; the reason names them, with numbers
    assert "phi" in de["why_no_rate"] and de["gamma"] is not None and de["gamma"] < 1
    assert data["versions"]["cvxpy"] and data["versions"]["clarabel"]


@pytest.mark.parametrize("rebuild", [False, True])
def test_valid_certificate_checks(cert_path, rebuild):
    res = check(cert_path, rebuild=rebuild)
    assert res.valid, res.summary()
    assert res.rebuilt is rebuild and res.checked


def _tampered(path, edit, *, restamp):
    data = json.loads(Path(path).read_text())
    edit(data)
    return issue(data) if restamp else data


def _first_proof(data, kind="smc"):
    return data["controllers"][kind]["proofs"][0]


@pytest.mark.parametrize("restamp", [False, True])
def test_edited_lyapunov_entry_fails_with_point_and_eigenvalue(cert_path, restamp):
    def edit(d):
        _first_proof(d)["P"][0][0][0] *= 1.5

    res = check(_tampered(cert_path, edit, restamp=restamp), rebuild=False)
    assert not res.valid
    lmi = [f for f in res.failures if "LMI" in f.what]
    assert lmi and lmi[0].node is not None and lmi[0].point is not None and lmi[0].eigenvalue is not None


def test_edited_rate_fails(cert_path):
    def edit(d):
        p = _first_proof(d)
        p["rate"] = p["rate"] - 1e-3  # claims more than proven
        d["controllers"]["smc"]["rate"] = p["rate"]

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("LMI" in f.what for f in res.failures)


def test_edited_multiplier_fails(cert_path):
    def edit(d):
        ell = _first_proof(d)["multipliers"]["ell"]
        ell[0] = [0.0 for _ in ell[0]]

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("side condition" in f.what or "LMI" in f.what for f in res.failures)


def test_unbacked_headline_numbers_fail(cert_path):
    def edit(d):
        d["controllers"]["smc"]["gamma"] = 3.0
        d["controllers"]["smc_de"]["rate"] = 0.97
        d["controllers"]["smc_de"]["strict"] = True

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    whats = " | ".join(f.what for f in res.failures)
    assert not res.valid and "gamma" in whats and "rate" in whats and "strict" in whats


def test_smaller_remainder_bound_fails(cert_path):
    def edit(d):
        p = _first_proof(d)
        p["remainder"]["entries"] = [[[0.0 for _ in row] for row in cell] for cell in p["remainder"]["entries"]]

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("remainder" in f.what for f in res.failures)


def test_edited_closed_loop_matrix_fails(cert_path):
    def edit(d):
        _first_proof(d)["closed_loop"][0][0][0] += 1e-3

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("closed-loop" in f.what for f in res.failures)


def test_edit_without_restamp_is_evident(cert_path):
    def edit(d):
        d["controllers"]["smc"]["argument"] += " "

    data = _tampered(cert_path, edit, restamp=False)
    assert digest(data) != data["digest"]
    assert not check(data, rebuild=False).valid


def test_optimal_inaccurate_recorded_is_rejected(cert_path):
    def edit(d):
        _first_proof(d)["solver"]["status"] = "optimal_inaccurate"

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("optimal_inaccurate" in f.what for f in res.failures)


def test_not_a_certificate(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("{}")
    with pytest.raises(CertificateError, match="not a"):
        load(bad)


def test_checker_never_imports_cvxpy(cert_path):
    code = (
        "import sys; from studio.pipeline import check; r = check(sys.argv[1], rebuild=True); "
        "assert r.valid, r.summary(); assert 'cvxpy' not in sys.modules, 'cvxpy imported'; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code, str(cert_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_cli_check_exit_codes(cert_path, tmp_path, capsys):
    from studio.cli import main

    assert main(["check", str(cert_path)]) == 0
    data = json.loads(Path(cert_path).read_text())
    _first_proof(data)["P"][0][0][0] *= 1.5
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["check", str(bad), "--no-rebuild"]) == 1
    assert "eigenvalue" in capsys.readouterr().out


def test_synthesize_writes_three_designs_side_by_side(synth_path):
    data = load(synth_path)
    designs = data["controllers"]["smc"]["designs"]
    assert {"hand_picked", "pole_placement", "synthesised", "summary"} <= set(designs)
    for name in ("hand_picked", "pole_placement", "synthesised"):
        d = designs[name]
        assert {"strict", "rate", "gamma", "controller", "proofs"} <= set(d)
        assert {"S", "Phi", "L"} <= set(d["controller"])
        assert designs["summary"][name]["S"] == d["controller"]["S"]
    hand, syn = designs["hand_picked"], designs["synthesised"]
    assert hand["controller"]["Phi"] == [[0.0]]
    assert syn["strict"] and syn["rate"] < hand["rate"] < 1.0 and syn["gamma"] >= hand["gamma"]
    assert syn["design"]["synthesis"]["lmi"] and all(r["status"] for r in syn["design"]["synthesis"]["lmi"])
    res = check(synth_path, rebuild=True)
    assert res.valid, res.summary()
    assert any(c.startswith("smc/synthesised") for c in res.checked)
    # second way: the synthesised loop, rebuilt from the certificate, on a dense grid of the physical box
    import itertools

    import numpy as np

    from studio.box import Box
    from studio.discretize import zoh
    from studio.loop import closed_loop_matrix
    from studio.pipeline import plant_of
    from studio.problem import load_problem
    from studio.smc import Controller

    c = syn["controller"]
    K = Controller(kind="smc", Ak=np.zeros((0, 0)), Bk=np.zeros((0, 2)), Ck=np.zeros((1, 0)),
                   Dk=np.array(c["Dk"]), Ts=data["ts"], S=np.array(c["S"]), Phi=np.array(c["Phi"]))
    sp, box = plant_of(load_problem(PROBLEM)), Box.from_dict(data["box"])
    worst = 0.0
    for th in itertools.product(*[np.linspace(lo, hi, 5) for lo, hi in zip(box.lo, box.hi)]):
        Ac, Bc, C = sp.matrices(box.params(th))
        Ad, Bd = zoh(Ac, Bc, data["ts"])
        worst = max(worst, max(abs(np.linalg.eigvals(closed_loop_matrix(Ad, Bd, C, K)))))
    assert worst < syn["rate"]


def test_tampered_compared_design_fails(synth_path):
    def edit(d):
        syn = d["controllers"]["smc"]["designs"]["synthesised"]
        syn["rate"] = syn["rate"] - 0.01

    res = check(_tampered(synth_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any(f.controller == "smc/synthesised" for f in res.failures)
