"""The README's commands and Python example run as written from a fresh checkout (after `./run main`), in a
temporary copy of the repository's problem files: every line exits 0 and writes what the README says."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def _command_lines():
    section = README[README.index("## Commands"):]
    block = re.search(r"```bash\n(.*?)```", section, flags=re.S).group(1)
    return [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.strip().startswith("#")]


@pytest.fixture(scope="module")
def checkout(tmp_path_factory):
    work = tmp_path_factory.mktemp("checkout")
    shutil.copytree(ROOT / "problems", work / "problems")
    return work


def test_the_two_commands_open_the_readme():
    first = _blocks("bash")[0].splitlines()
    assert first[0].startswith("./run main") and first[1].startswith("./run tests")
    assert (ROOT / "run").stat().st_mode & 0o111


def test_every_command_runs_as_written(checkout):
    lines = _command_lines()
    assert len(lines) >= 8
    for line in lines:
        if line.startswith("cc ") and shutil.which("cc") is None:
            pytest.skip("no C compiler 'cc' on this machine")
        cmd = line.replace(".venv/bin/studio", f"'{sys.executable}' -m studio", 1)
        proc = subprocess.run(cmd, shell=True, cwd=checkout, capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, f"{line}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
        assert "Traceback" not in proc.stderr
    out = checkout / "out"
    # what the README says the commands write
    for name in ("results.json", "drive.csv", "drive.tim", "predicted_model.csv", "predicted_system.csv",
                 "report.html", "certificate.json", "tracking_smc_de.png"):
        assert (out / "qc" / name).is_file(), name
    assert (out / "qc_export" / "smc_de" / "controller.json").is_file()
    assert {"model.npz", "plant.toml", "validation.png", "identification.json"} <= {
        p.name for p in (out / "id").iterdir()}
    assert (out / "sweep" / "sweep.csv").is_file() and (out / "sweep" / "sweep_summary.png").is_file()
    assert (out / "measured" / "results.json").is_file() and (out / "measured_rsp" / "results.json").is_file()


def test_python_example_runs(checkout):
    code = next(b for b in _blocks("python") if "studio.run(" in b)
    proc = subprocess.run([sys.executable, "-c", code], cwd=checkout, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_readme_links_exist():
    for target in re.findall(r"\]\(([^)#]+)\)", README):
        if not target.startswith("http"):
            assert (ROOT / target).exists(), target
