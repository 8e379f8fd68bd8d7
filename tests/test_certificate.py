"""The certificate file and its solver-free checker (studio.certificate, studio check)."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from studio.certificate import Certificate, check, digest, issue, load
from studio.errors import CertificateError

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "quarter_car_paper.toml"


@pytest.fixture(scope="module")
def cert_path(tmp_path_factory):
    from studio.lmi.certify import certify_problem
    from studio.problem import load_problem

    cert = certify_problem(load_problem(PROBLEM), kinds=["smc", "smc_de"])
    return Certificate(cert).to_json(tmp_path_factory.mktemp("cert") / "certificate.json")


def test_certificate_schema_and_honesty(cert_path):
    data = load(cert_path)
    assert data["problem"] == "quarter_car_paper"
    for kind in ("smc", "smc_de"):
        e = data["controllers"][kind]
        assert {"strict", "rate", "gamma", "argument"} <= set(e)
        assert isinstance(e["strict"], bool)
        for p in e["proofs"]:
            assert p["solver"]["status"] == "optimal"
            assert p["P"] and p["matrices"] and p["delta"]
    de = data["controllers"]["smc_de"]
    # z = 1 meets the estimator's integrator: no strict margin, and the certificate says so
    assert de["strict"] is False and de["rate"] is None
    assert "z = 1" in de["unit_circle_mode"] and "Remedy" in de["unit_circle_mode"]
    assert data["versions"]["cvxpy"] and data["versions"]["clarabel"]


@pytest.mark.parametrize("rebuild", [False, True])
def test_valid_certificate_checks(cert_path, rebuild):
    res = check(cert_path, rebuild=rebuild)
    assert res.valid, res.summary()
    assert res.rebuilt is rebuild and res.checked


def _tampered(cert_path, edit, *, restamp):
    data = json.loads(Path(cert_path).read_text())
    edit(data)
    return issue(data) if restamp else data


def _first_proof(data):
    return data["controllers"]["smc"]["proofs"][0]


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
        _first_proof(d)["rate"] = 0.99  # claims more than proven (the proof is at rate 1)

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("LMI" in f.what for f in res.failures)


def test_unbacked_headline_numbers_fail(cert_path):
    def edit(d):
        d["controllers"]["smc"]["gamma"] = 0.9
        d["controllers"]["smc_de"]["rate"] = 0.97
        d["controllers"]["smc_de"]["strict"] = True

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    whats = " | ".join(f.what for f in res.failures)
    assert not res.valid and "gamma" in whats and "rate" in whats and "strict" in whats


def test_smaller_remainder_radius_fails(cert_path):
    def edit(d):
        _first_proof(d)["delta"] = [0.0 for _ in _first_proof(d)["delta"]]

    res = check(_tampered(cert_path, edit, restamp=True), rebuild=False)
    assert not res.valid and any("remainder" in f.what for f in res.failures)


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
        "import sys; from studio.certificate import check; r = check(sys.argv[1], rebuild=True); "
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
