"""The command in a separate process: paths that would block (FIFOs, devices) are refused at once, and
Ctrl-C at any moment (while the package imports, while it works) ends with exit 130 and one line, no
traceback, nothing written."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import PROBLEMS, ROOT

PAPER = PROBLEMS / "quarter_car_paper.toml"
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
       "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def _studio(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "studio", *args], capture_output=True, text=True, env=ENV,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "pipe.csv"
    os.mkfifo(path)
    return path


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
@pytest.mark.parametrize("what, argv, message", [
    ("check", lambda f, t: ["check", str(f)], "certificate file '{f}' is a FIFO (named pipe), not a regular file"),
    ("problem", lambda f, t: ["run", str(f), "--out", str(t / "out")],
     "problem file '{f}' is a FIFO (named pipe), not a regular file"),
    ("target", lambda f, t: ["run", str(PAPER), "--target", str(f), "--out", str(t / "out"), "--no-report"],
     "CSV file '{f}' is a FIFO (named pipe), not a regular file"),
    ("record", lambda f, t: ["identify", str(f), "--inputs", "x_0", "--outputs", "y", "--out", str(t / "out"),
                             "--quiet"], "CSV file '{f}' is a FIFO (named pipe), not a regular file"),
], ids=lambda x: x if isinstance(x, str) and " " not in x else None)
def test_fifo_is_refused_without_blocking(tmp_path, fifo, what, argv, message):
    proc = _studio(*argv(fifo, tmp_path), timeout=120)  # a reader that opens the FIFO would block forever
    assert proc.returncode == 2, proc.stderr
    assert message.format(f=fifo) in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "out").exists()
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_dev_zero_is_refused_without_reading(tmp_path):
    proc = _studio("check", "/dev/zero", timeout=120)  # read whole, /dev/zero never ends
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("studio check: error: certificate file '/dev/zero' is a character device, not a "
                                   "regular file; give the path of a file")


def _interrupt(argv, delay, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "studio", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV, stdin=subprocess.DEVNULL)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    return proc.returncode, err


def test_ctrl_c_at_any_moment_exits_130_with_one_line(tmp_path):
    """SIGINT at several moments from 0.1 s on: while the package imports (seconds on a loaded machine) and
    while it works. A signal that lands before the interpreter reaches the package's code (the first tens of
    ms, Python's own start-up) cannot be handled by any program; such a sample is taken again later."""
    out = tmp_path / "out"
    argv = ["run", str(PAPER), "--out", str(out)]
    seen = []
    for delay in (0.1, 0.3, 0.6, 1.0, 1.5, 2.5, 4.0):
        rc, err = _interrupt(argv, delay, tmp_path)
        if rc == 0:  # the run was over before the signal: later delays cannot interrupt it either
            break
        if "Traceback" in err and str(ROOT / "studio") not in err:
            continue  # the signal came during Python's own start-up, before any of the package's code
        assert rc == 130, f"SIGINT after {delay} s: exit {rc}\n{err}"
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        last = err.strip().splitlines()[-1]
        assert last in ("studio: interrupted while starting; nothing was done",
                        "studio run: interrupted; nothing new was published"), err
        assert not out.exists() and not list(tmp_path.glob(".out*")), list(tmp_path.iterdir())
        seen.append(delay)
    assert len(seen) >= 3, f"only {seen} of the interrupts reached the package"


def test_problem_file_named_by_a_certificate_is_a_fifo(tmp_path):
    """A certificate naming a FIFO as its problem file: the reason says what the path is (never opened)."""
    from studio.pipeline import _named_problem_file

    fifo = tmp_path / "p.toml"
    os.mkfifo(fifo)
    path, why = _named_problem_file({"problem_file": str(fifo)}, {})
    assert path is None and f"the problem file {fifo} named by the certificate is a FIFO (named pipe)" in why
    path, why = _named_problem_file({"problem_file": str(tmp_path / "gone.toml")}, {})
    assert path is None and "does not exist" in why
