"""What a new user reads first: the command line's --help, the install lines of ./run and the import of a
clone named studio."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from studio.cli import SUBCOMMANDS, build_parser, epilog, plain
from studio.errors import EXIT_CODES
from studio.problem import VerifySpec
from studio.sweep import SweepSpec

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _help(*command) -> str:
    parser = build_parser()
    if not command:
        return parser.format_help()
    sub = next(a for a in parser._actions if a.dest == "command")  # the sub-parsers
    return sub.choices[command[0]].format_help()


def _codes(text) -> set:
    words = " ".join(text.split())
    listed = re.search(r"exit codes: (.*?)\. What", words).group(1)
    return {int(c) for c in re.findall(r"(?:^|, )(\d+) ", listed)}


@pytest.mark.parametrize("command", [(), *[(name,) for name, _ in SUBCOMMANDS]])
def test_help_has_no_docstring_markup(command):
    text = _help(*command)
    assert not re.search(r":[a-z]+:`", text) and "``" not in text, text


def test_plain_strips_sphinx_roles():
    assert plain(":mod:`studio.pipeline` and :class:`~studio.errors.StudioError`, ``x``") == (
        "studio.pipeline and StudioError, `x`")


def test_each_command_lists_the_exit_codes_it_can_return():
    assert _codes(_help()) == set(EXIT_CODES) == {0, 1, 2, 3, 130}
    assert _codes(_help("check")) == {0, 1, 2, 130}  # check designs nothing: no 3
    assert _codes(_help("run")) == {0, 2, 3, 130} and _codes(_help("identify")) == {0, 2, 130}
    assert _codes(_help("certify")) == {0, 1, 2, 3, 130} and _codes(_help("sweep")) == {0, 2, 3, 130}


def test_the_readme_and_the_help_say_the_same_exit_codes():
    sentence = " ".join(README[README.index("Exit codes of every command"):].split())
    for code, words in EXIT_CODES.items():
        assert f"{code} {words}" in sentence, (code, words)
    assert epilog().startswith("exit codes: " + ", ".join(f"{c} {w}" for c, w in EXIT_CODES.items()) + ".")


def test_rpc3_is_named_where_files_are_read():
    assert "RPC III" in " ".join(_help("run").split()).split("--target TARGET")[-1].split("--no-report")[0]
    ident = " ".join(_help("identify").split())
    assert "RPC III" in ident.split("positional arguments:")[1].split("options:")[0]


def test_every_option_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        for action in p._actions:
            assert action.help, f"studio {name} {action.option_strings or action.dest} has no help"
    ident = " ".join(_help("identify").split())
    assert "PO-MOESP" in ident and "N4SID" in ident and "impose D = 0" in ident


def test_sweep_defaults_are_the_problem_files():
    assert SweepSpec().samples == VerifySpec().samples == VerifySpec.samples
    assert SweepSpec().grid == VerifySpec().grid and SweepSpec().point_seed == VerifySpec().seed
    parser = build_parser()
    args = parser.parse_args(["sweep", "p.toml"])
    assert args.samples == VerifySpec().samples and args.grid == VerifySpec().grid
    assert f"default {VerifySpec().samples}" in " ".join(_help("sweep").split())


def test_readme_says_how_long_the_tests_take():
    assert re.search(r"\./run tests .*about \d+ minutes on 2 cores", README)


def test_run_prints_one_line_per_install_step(tmp_path):
    """./run with a stand-in Python (venv and pip recorded, nothing installed): one line per step, pip quiet."""
    import shutil

    work = tmp_path / "clone"
    work.mkdir()
    for name in ("run", "pyproject.toml"):
        shutil.copy(ROOT / name, work / name)
    calls = tmp_path / "calls.txt"
    stub = (f"#!/bin/sh\necho \"$@\" >> '{calls}'\n"
            "case \"$1\" in -c) exit 1;; esac\n"
            "if [ \"$1 $2\" = \"-m venv\" ]; then mkdir -p \"$3/bin\"; cp \"$0\" \"$3/bin/python\"; "
            "printf '#!/bin/sh\\necho studio \"$@\"\\n' > \"$3/bin/studio\"; chmod +x \"$3/bin/studio\"; fi\n")
    fake = tmp_path / "python3"
    fake.write_text(stub)
    fake.chmod(0o755)
    proc = subprocess.run(["./run", "main"], cwd=work, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHON": str(fake)})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert [ln.split()[1] for ln in lines] == ["creating", "upgrading", "installing", ".venv"], lines
    assert all(ln.startswith("./run: ") for ln in lines)
    assert proc.stdout.startswith("studio run problems/quarter_car_paper.toml")
    pip = [ln for ln in calls.read_text().splitlines() if ln.startswith("-m pip")]
    assert len(pip) == 2 and all("-qq" in ln for ln in pip)


@pytest.mark.parametrize("noise", [None, [1e-4, 1e-3]])
def test_legend_explains_only_the_columns_shown(noise):
    import tomllib

    import studio
    from studio.problem import parse_problem
    from studio.report import vaf_table

    path = ROOT / "problems" / "quarter_car_paper.toml"
    data = tomllib.loads(path.read_text())
    data["target"]["length"] = 3.0
    data["verify"] = {"points": ["random"], "samples": 2} | ({"noise": noise} if noise else {})
    res = studio.run(parse_problem(data, path=path, file_hash=""), verify=True)
    lines = vaf_table(res).splitlines()
    columns, legend = lines[1].split(), next(ln for ln in lines if ln.startswith("ideal:"))
    assert ("rig" in columns) == (noise is not None) == ("rig:" in legend)
    assert "worst" in columns and "worst:" in legend


def test_the_readme_warns_of_a_script_next_to_a_clone_named_studio(tmp_path):
    """The README's note is true: next to a clone named studio, `import studio` is the repository folder (an empty
    namespace package), whatever is installed; from another folder the package is imported."""
    (tmp_path / "studio").symlink_to(ROOT, target_is_directory=True)
    code = "import studio; print(getattr(studio, '__file__', None), hasattr(studio, 'run'))"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    beside = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60,
                            env=env)
    assert beside.stdout.split() == ["None", "False"], beside.stderr  # namespace package: no __file__, no run
    note = " ".join(README.split())
    assert "module 'studio' has no attribute 'run'" in note and "clone under another name" in note
