"""Output folders: only ever studio's, never an input, locked before the work, complete or absent.

Every refused case ends with exit 2, one message that says what is wrong and what to do, no traceback, and
the folder tree exactly as before (nothing deleted, nothing changed, nothing written). Faults while writing
(a full disk, a failing final rename) keep the previous output under its own name and leave no temporary
folder behind."""

from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys

import pytest
from conftest import PROBLEMS

from studio.cli import main
from studio.errors import OutputError
from studio.io.outdir import MARKER, OutputFolder, check_writable

PAPER = PROBLEMS / "quarter_car_paper.toml"
RECORD = PROBLEMS / "quarter_car_record.csv"
TARGET = PROBLEMS / "quarter_car_road.csv"


def _tree(root) -> dict:
    """Every entry below ``root`` with its content (files) or None (folders, links): the before/after picture."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = os.path.join(dirpath, name)
            rel = os.path.relpath(p, root)
            if os.path.islink(p):
                out[rel] = ("link", os.readlink(p))
            elif os.path.isfile(p):
                with open(p, "rb") as fh:
                    out[rel] = fh.read()
            else:
                out[rel] = None
    return out


def _dead_pid() -> int:
    """The PID of a process that has ended."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _user_folder(t, name="mine"):
    d = t / name
    (d / "sub").mkdir(parents=True)
    (d / "notes.txt").write_text("my notes\n")
    (d / "sub" / "data.csv").write_text("1,2\n")
    return d


def _studio_folder(path, entries=None, command="run"):
    """A folder as studio publishes it: its files and the marker listing them."""
    path.mkdir(parents=True)
    entries = entries or {"results.json": '{"old": true}\n'}
    for name, text in entries.items():
        (path / name).write_text(text)
    (path / MARKER).write_text(json.dumps({"written_by": "studio", "command": command, "entries": sorted(entries)}))
    return path


def _with_problem(t):
    d = t / "work"
    d.mkdir()
    p = d / "p.toml"
    p.write_text(PAPER.read_text())
    return p


def _file_target_problem(t):
    d = t / "proj"
    (d / "data").mkdir(parents=True)
    (d / "data" / "road.csv").write_text(TARGET.read_text())
    text = PAPER.read_text()
    start = text.index("[target]")
    end = text.index("\n[", start + 1)
    p = d / "p.toml"
    p.write_text(text[:start] + '[target]\nkind = "file"\nfile = "data/road.csv"\n' + text[end:])
    return p


def _put(path, source):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(source.read_text())
    return path


def _symlink(t, name, to):
    os.symlink(to, t / name)
    return t / name


NOT_MINE = r"the folder holds files studio did not write: notes.txt, sub/; pick a new folder or --force"
INPUT = r"an input of this run; studio replaces its output folder as a whole, so pick a folder that holds no input"

# (case, argv(tmp) -> list, message pattern)
CASES = [
    ("run into a user's folder", lambda t: ["run", str(PAPER), "--out", str(_user_folder(t))], NOT_MINE),
    ("certify into a user's folder", lambda t: ["certify", str(PAPER), "--out", str(_user_folder(t))], NOT_MINE),
    ("export into a user's folder", lambda t: ["export", str(PAPER), "--out", str(_user_folder(t))], NOT_MINE),
    ("sweep into a user's folder", lambda t: ["sweep", str(PAPER), "--scheduler", "serial", "--out",
                                              str(_user_folder(t))], NOT_MINE),
    ("identify into a user's folder", lambda t: ["identify", str(RECORD), "--inputs", "x_0", "--outputs",
                                                 "body_velocity", "--out", str(_user_folder(t))], NOT_MINE),
    ("a user's file in studio's folder", lambda t: (_studio_folder(t / "o"), (t / "o" / "mine.txt").write_text("x"))
     and ["run", str(PAPER), "--out", str(t / "o")], r"did not write: mine.txt; pick a new folder or --force"),
    ("a folder without the marker", lambda t: _studio_folder(t / "o").joinpath(MARKER).unlink()
     or ["run", str(PAPER), "--out", str(t / "o")], r"did not write: results.json; pick"),
    ("many user files", lambda t: [(t / "o" / f"f{i}").parent.mkdir(exist_ok=True) or (t / "o" / f"f{i}").write_text(
        "x") for i in range(8)] and ["run", str(PAPER), "--out", str(t / "o")], r"f0, f1, f2, f3, f4 and 3 more"),
    ("--out holds the problem file", lambda t: ["run", str(_with_problem(t)), "--out", str(t / "work")],
     r"--out '.*work' holds the problem file '.*p\.toml', " + INPUT),
    ("--out holds the problem file, --force", lambda t: ["run", str(_with_problem(t)), "--out", str(t / "work"),
                                                         "--force"], r"holds the problem file"),
    ("--out an ancestor of the problem file", lambda t: ["certify", str(_with_problem(t)), "--out", str(t)],
     r"holds the problem file"),
    ("--out holds --target", lambda t: ["run", str(PAPER), "--target", str(_put(t / "o" / "t.csv", TARGET)),
                                        "--out", str(t / "o"), "--force"],
     r"holds the target file '.*t\.csv', " + INPUT),
    ("--out holds the problem's target file", lambda t: ["run", str(_file_target_problem(t)), "--out",
                                                         str(t / "proj" / "data"), "--force"],
     r"holds the target file '.*road\.csv'"),
    ("--out holds the record", lambda t: ["identify", str(_put(t / "o" / "r.csv", RECORD)), "--inputs", "x_0",
                                          "--outputs", "body_velocity", "--out", str(t / "o"), "--force"],
     r"holds the record '.*r\.csv', " + INPUT),
    ("--out holds the validation record", lambda t: ["identify", str(RECORD), "--validate",
                                                     str(_put(t / "o" / "v.csv", RECORD)), "--inputs", "x_0",
                                                     "--outputs", "body_velocity", "--out", str(t / "o"), "--force"],
     r"holds the validation record"),
    ("--out is the problem file", lambda t: ["export", str(_with_problem(t)), "--out", str(t / "work" / "p.toml")],
     r"is a file, not a folder"),
    ("--out below a file", lambda t: (t / "f").write_text("x") and ["run", str(PAPER), "--out", str(t / "f" / "o")],
     r"cannot be created: '.*f' is a file; choose another --out"),
    ("dangling symlink", lambda t: ["run", str(PAPER), "--out", str(_symlink(t, "o", t / "gone"))],
     r"--out '.*o' is a symbolic link to '.*gone', which does not exist; give a folder path or remove the link"),
    ("symlink to a user's folder", lambda t: ["run", str(PAPER), "--out", str(_symlink(t, "o", _user_folder(t)))],
     NOT_MINE),
    ("--out holds the problem file through a symlink", lambda t: ["run", str(_with_problem(t)), "--out",
                                                                  str(_symlink(t, "o", t / "work")), "--force"],
     r"holds the problem file"),
]

CWD_CASES = [
    ("--out .", ".", "run"),
    ("--out . with --force", ".", "certify"),
    ("--out ..", "..", "export"),
    ("--out the current folder by its path", "{cwd}", "sweep"),
    ("--out /", "/", "run"),
]


def _call(args, capsys):
    try:
        rc = main(args)
    except SystemExit as exc:
        rc = exc.code
    captured = capsys.readouterr()
    return rc, captured.err + captured.out


@pytest.mark.parametrize("case, argv, pattern", CASES, ids=[c[0] for c in CASES])
def test_refused_out_changes_nothing(tmp_path, capsys, case, argv, pattern):
    args = argv(tmp_path)
    before = _tree(tmp_path)
    rc, text = _call(args, capsys)
    assert rc == 2, f"{case}: exit {rc}\n{text}"
    assert "Traceback" not in text
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"studio {args[0]}: error: "), text
    assert re.search(pattern, text), f"{case}: {pattern!r} not in\n{text}"
    assert _tree(tmp_path) == before, f"{case}: the folder tree changed"


@pytest.mark.parametrize("case, out, command", CWD_CASES, ids=[c[0] for c in CWD_CASES])
def test_out_is_the_current_folder_or_holds_it(tmp_path, capsys, monkeypatch, case, out, command):
    cwd = tmp_path / "here"
    cwd.mkdir()
    (cwd / "notes.txt").write_text("mine\n")
    monkeypatch.chdir(cwd)
    before = _tree(tmp_path)
    extra = ["--force"] if "force" in case else []
    rc, text = _call([command, str(PAPER), "--out", out.format(cwd=cwd), *extra], capsys)
    assert rc == 2 and "Traceback" not in text, text
    assert re.search(r"error: --out '.*' is the current folder or holds it; studio replaces its output folder as "
                     r"a whole, so pick a new sub-folder \(e\.g\. --out out/NAME\)$", text.strip()), text
    assert _tree(tmp_path) == before


def _deny(monkeypatch, folder):
    """What a user other than root meets in a folder of mode 000 (so that the test runs as root too): no access
    to it, and no stat of anything below it."""
    access, stat, lstat = os.access, os.stat, os.lstat

    def below(p):
        return os.path.abspath(os.fspath(p)).startswith(str(folder) + os.sep)

    def denied(real):
        def call(p, *a, **kw):
            if below(p):
                raise PermissionError(errno.EACCES, "Permission denied", os.fspath(p))
            return real(p, *a, **kw)
        return call

    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if os.fspath(p) == str(folder) or below(p)
                        else access(p, mode))
    monkeypatch.setattr(os, "stat", denied(stat))
    monkeypatch.setattr(os, "lstat", denied(lstat))


def test_unreadable_parent_is_one_line(tmp_path, capsys, monkeypatch):
    """`--out` inside a folder that cannot be read or entered."""
    locked = tmp_path / "locked"
    locked.mkdir()
    _deny(monkeypatch, locked)
    before = _tree(tmp_path)
    for out in (locked / "o", locked / "a" / "b"):
        rc, text = _call(["run", str(PAPER), "--out", str(out), "--quiet"], capsys)
        assert rc == 2 and "Traceback" not in text and len(text.strip().splitlines()) == 1, text
        assert re.search(r"cannot use --out '.*': '.*locked' cannot be read \(permission denied\); choose another "
                         r"--out", text), text
    rc, text = _call(["run", str(PAPER), "--out", str(locked), "--quiet"], capsys)
    assert rc == 2 and text.strip() == (f"studio run: error: the output folder {str(locked)!r} is read-only or "
                                        f"unreadable; choose another --out")
    assert _tree(tmp_path) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads folders of mode 000")
def test_unreadable_parent_for_real(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0)
    try:
        rc, text = _call(["run", str(PAPER), "--out", str(locked / "o"), "--quiet"], capsys)
    finally:
        locked.chmod(0o700)
    assert rc == 2 and "Traceback" not in text and "cannot be read" in text, text


def test_read_only_studio_folder(tmp_path, monkeypatch):
    out = _studio_folder(tmp_path / "o")
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if os.fspath(p) == str(out) else real(p, mode))
    with pytest.raises(OutputError, match="is read-only or unreadable; choose another --out"):
        check_writable(out)


# ------------------------------------------------------------------------------------- what is accepted
def test_accepted_folders(tmp_path):
    (tmp_path / "empty").mkdir()
    assert check_writable(tmp_path / "empty") == (tmp_path / "empty").resolve()  # an empty folder is fine
    assert check_writable(tmp_path / "new" / "deeper") == (tmp_path / "new" / "deeper").resolve()
    run_folder = _studio_folder(tmp_path / "run", {"results.json": "{}", "drive.csv": "t\n"})
    _studio_folder(run_folder / "export", {"controller.json": "{}"}, command="export")  # a nested output
    (run_folder / ".export.lock").write_text(str(_dead_pid()))  # a nested writer's leftover
    assert check_writable(run_folder) == run_folder.resolve()
    mine = _user_folder(tmp_path)
    with pytest.raises(OutputError, match="did not write"):
        check_writable(mine)
    assert check_writable(mine, force=True) == mine.resolve()
    assert (mine / "notes.txt").read_text() == "my notes\n"  # checking changes nothing
    link = _symlink(tmp_path, "link", run_folder)
    assert check_writable(link) == run_folder.resolve()


def test_folders_written_before_the_marker(tmp_path):
    """A run folder of an earlier version: results.json lists every file with its SHA-256; the folder holding
    only `studio export`'s default sub-folder is studio's too."""
    import hashlib

    old = tmp_path / "old"
    old.mkdir()
    (old / "drive.csv").write_text("t,x_0\n")
    (old / "results.json").write_text(json.dumps({"files": {"drive.csv": hashlib.sha256(b"t,x_0\n").hexdigest()}}))
    (old / "certificate.json").write_text(json.dumps({"format": "studio-certificate/2"}))
    assert check_writable(old) == old.resolve()
    (old / "drive.csv").write_text("edited by hand\n")  # the manifest no longer matches: not provably studio's
    with pytest.raises(OutputError, match="did not write: certificate.json, drive.csv, results.json; pick"):
        check_writable(old)
    parent = tmp_path / "qc"
    _studio_folder(parent / "export", {"controller.json": "{}"}, command="export")
    assert check_writable(parent) == parent.resolve()


def test_force_replaces_a_user_folder_only_when_asked(tmp_path):
    mine = _user_folder(tmp_path)
    with pytest.raises(OutputError, match="did not write"):
        OutputFolder(mine)
    with OutputFolder(mine, force=True, command="test") as tmp:
        (tmp / "results.json").write_text("{}")
    assert sorted(p.name for p in mine.iterdir()) == [MARKER, "results.json"]
    marker = json.loads((mine / MARKER).read_text())
    assert marker["entries"] == ["results.json"] and marker["command"] == "test"
    with OutputFolder(mine) as tmp:  # now it is studio's
        (tmp / "results.json").write_text("{}")


# ------------------------------------------------------------------------------------- lock and leftovers
def test_lock_is_taken_before_the_work(tmp_path):
    out = tmp_path / "o"
    lock = tmp_path / ".o.lock"
    folder = OutputFolder(out)
    assert not lock.exists()
    with folder as tmp:
        assert lock.read_text() == str(os.getpid())  # while the work runs
        assert tmp.is_dir() and tmp.parent == tmp_path and not out.exists()
        (tmp / "a.txt").write_text("a")
    assert not lock.exists() and (out / "a.txt").read_text() == "a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_busy_folder_is_refused_at_once(tmp_path, capsys):
    out = _studio_folder(tmp_path / "o")
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / ".o.lock").write_text(str(other.pid))
        before = _tree(tmp_path)
        rc, text = _call(["run", str(PAPER), "--out", str(out), "--quiet"], capsys)
        assert _tree(tmp_path) == before
    finally:
        other.kill()
        other.wait()
    assert rc == 2 and "Traceback" not in text
    assert re.search(rf"is busy: another studio command \(PID {other.pid}\) is writing it; wait for it or choose "
                     r"another --out \(or remove '.*\.o\.lock' if no studio command is running\)", text), text


def test_leftovers_of_killed_runs_are_cleaned(tmp_path):
    out = _studio_folder(tmp_path / "o")
    dead = _dead_pid()
    (tmp_path / ".o.lock").write_text(str(dead))  # stale lock
    (tmp_path / f".o.tmp-{dead}").mkdir()  # half-written folder of a killed run
    (tmp_path / f".o.tmp-{dead}" / "drive.csv").write_text("half")
    _studio_folder(tmp_path / f".o.old-{dead}")  # an old output a killed publish had not removed yet
    (tmp_path / ".other.tmp-1").mkdir()  # another folder's: not touched
    with OutputFolder(out) as tmp:
        (tmp / "results.json").write_text('{"new": true}')
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.tmp-1", "o"]
    assert (out / "results.json").read_text() == '{"new": true}'


def test_killed_between_the_renames_restores_the_previous_output(tmp_path):
    """A publish killed after moving the old folder aside: the next command puts it back under its own name
    first, so a failing second command still leaves it there."""
    dead = _dead_pid()
    _studio_folder(tmp_path / f".o.old-{dead}", {"results.json": "previous"})
    out = tmp_path / "o"
    with pytest.raises(RuntimeError):
        with OutputFolder(out):
            raise RuntimeError("the work fails")
    assert (out / "results.json").read_text() == "previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


# ------------------------------------------------------------------------------------- faults while writing
def test_failed_publish_keeps_the_previous_output_under_its_name(tmp_path, monkeypatch):
    out = _studio_folder(tmp_path / "o", {"results.json": "previous"})
    real = os.replace

    def replace(src, dst):
        if os.path.basename(os.fspath(src)).startswith(".o.tmp-"):
            raise OSError(errno.EXDEV, "Invalid cross-device link")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OutputError) as info:
        with OutputFolder(out) as tmp:
            (tmp / "results.json").write_text("new")
    assert str(info.value) == (f"cannot publish the output folder {str(out)!r}: Invalid cross-device link; the "
                               f"previous output is unchanged in {str(out)!r}")
    assert (out / "results.json").read_text() == "previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_failed_publish_and_failed_restore_say_where_the_output_is(tmp_path, monkeypatch):
    out = _studio_folder(tmp_path / "o", {"results.json": "previous"})
    real = os.replace

    def replace(src, dst):
        if os.path.basename(os.fspath(src)).startswith((".o.tmp-", ".o.old-")):
            raise OSError(errno.EIO, "Input/output error")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OutputError, match=r"the previous output is in '.*\.o\.old-\d+'; rename it to '.*o'"):
        with OutputFolder(out) as tmp:
            (tmp / "results.json").write_text("new")
    old = [p for p in tmp_path.iterdir() if p.name.startswith(".o.old-")]
    assert len(old) == 1 and (old[0] / "results.json").read_text() == "previous"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name or p.name.endswith(".lock")]
    monkeypatch.setattr(os, "replace", real)
    with OutputFolder(out):  # the next command puts it back before anything else
        assert (out / "results.json").read_text() == "previous"


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EDQUOT])
def test_disk_full_while_writing(tmp_path, err):
    out = _studio_folder(tmp_path / "o", {"results.json": "previous"})
    with pytest.raises(OutputError) as info:
        with OutputFolder(out) as tmp:
            (tmp / "drive.csv").write_text("half")
            raise OSError(err, os.strerror(err), str(tmp / "drive.tim"))
    assert str(info.value) == (f"cannot write the output folder {str(out)!r}: {os.strerror(err)} (drive.tim); "
                               f"nothing was published and the previous output is unchanged")
    assert _tree(tmp_path) == {"o": None, "o/results.json": b"previous", f"o/{MARKER}": (out / MARKER).read_bytes()}


def test_other_errors_of_the_work_pass_through(tmp_path):
    with pytest.raises(FileNotFoundError):  # not a write fault: not turned into an output error
        with OutputFolder(tmp_path / "a" / "o"):
            raise FileNotFoundError(errno.ENOENT, "No such file", str(tmp_path / "input.csv"))
    assert list(tmp_path.iterdir()) == []  # the folders it had created are gone too


def test_cli_disk_full_keeps_the_previous_output(tmp_path, capsys, monkeypatch):
    import studio.report

    out = _studio_folder(tmp_path / "o", {"results.json": "previous"})
    before = _tree(tmp_path)

    def write_results(res, folder, **kw):
        (folder / "drive.csv").write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device", str(folder / "drive.tim"))

    monkeypatch.setattr(studio.report, "write_results", write_results)
    rc, text = _call(["run", str(PAPER), "--out", str(out), "--no-report", "--quiet"], capsys)
    assert rc == 2 and "Traceback" not in text
    assert text.strip() == (f"studio run: error: cannot write the output folder {str(out)!r}: No space left on "
                            f"device (drive.tim); nothing was published and the previous output is unchanged")
    assert _tree(tmp_path) == before
