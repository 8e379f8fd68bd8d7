"""Output folders that are complete or absent, and only ever studio's (every command that writes a folder uses
:class:`OutputFolder`).

A command takes the folder's lock (``.NAME.lock`` beside it, created with ``O_EXCL``, holding the writer's PID)
*before* its work, writes into a private temporary folder beside the target (``.NAME.tmp-PID``) and publishes
it by ``rename`` when everything is written: readers see the previous complete folder or the new complete one,
never a mixture. A second command into the same folder fails at once with :class:`~studio.errors.OutputError`
(exit 2) instead of interleaving; a lock left by a process that no longer exists is taken over, and the
leftovers of a killed writer (its temporary folder, a previous output it had moved aside) are removed or put
back by the next command into the same folder. An error, a full disk or Ctrl-C removes the temporary folder and
leaves the previous folder in place; a publish that fails puts the previous folder back under its own name.

A folder is studio's only if studio wrote it: every published folder holds a marker (``.studio-output``, JSON
with the names of the entries written). ``--out`` on an existing folder holding anything studio did not write is
refused (exit 2), never emptied, unless the caller passes ``force``; an empty folder is fine. ``--out`` may never
be, or hold, an input of the run, nor be the current folder or one of its ancestors (refused even with
``force``).

Files of the *other* command that shares a folder (``studio certify`` writes ``certificate.json`` beside
the run's ``results.json``) are carried over into the new folder only when the caller says they belong to
the same problem (``keep``); anything else of the old folder goes with it.

:func:`file_digests` lists the files of a folder with their SHA-256 (``results.json`` holds that list
under ``"files"``, written last).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from ..errors import OutputError

__all__ = ["OutputFolder", "file_digests", "check_writable", "MARKER"]

#: the file that makes a folder studio's (JSON: the entries studio wrote)
MARKER = ".studio-output"
_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?:lock|tmp-(?P<tmp>\d+)|old-(?P<old>\d+))$")
_DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO}


def _accessible(path: Path, mode: int) -> bool:
    return os.access(path, mode)


def _legacy_entries(folder: Path) -> set:
    """The entries of a run folder written before the marker existed: ``results.json`` lists every file of the
    run with its SHA-256 (all must match), and ``certificate.json`` beside it is a studio certificate."""
    try:
        data = json.loads((folder / "results.json").read_text())
        files = data.get("files") if isinstance(data, dict) else None
        if not isinstance(files, dict) or not files:
            return set()
        for rel, digest in files.items():
            if hashlib.sha256((folder / rel).read_bytes()).hexdigest() != digest:
                return set()
    except (OSError, ValueError, TypeError):
        return set()
    entries = {str(rel).split("/")[0] for rel in files} | {"results.json"}
    try:
        cert = json.loads((folder / "certificate.json").read_text())
        if isinstance(cert, dict) and str(cert.get("format", "")).startswith("studio"):
            entries.add("certificate.json")
    except (OSError, ValueError):
        pass
    return entries


def _foreign(folder: Path) -> list:
    """Names of the entries of an existing ``folder`` that studio did not write (sorted; folders end in ``/``):
    all but those its marker lists, studio's nested output folders and the leftovers of studio's writers."""
    try:
        entries = sorted(folder.iterdir())
    except OSError as exc:
        raise OutputError(f"the output folder {str(folder)!r} cannot be read ({exc.strerror}); choose another "
                          f"--out") from None
    if not entries:
        return []
    written: set = set()
    if (folder / MARKER).is_file():
        try:
            data = json.loads((folder / MARKER).read_text())
            written = {str(e) for e in data.get("entries", ())} if isinstance(data, dict) else set()
        except (OSError, ValueError, TypeError, AttributeError):
            written = set()
    elif (folder / "results.json").is_file():
        written = _legacy_entries(folder)
    foreign = []
    for e in entries:
        if e.name == MARKER or e.name in written or _LEFTOVER.match(e.name):
            continue
        if e.is_dir() and not e.is_symlink() and (e / MARKER).is_file():  # a nested output (export/ of a run)
            continue
        foreign.append(e.name + ("/" if e.is_dir() else ""))
    return foreign


def check_writable(out: str | Path, *, inputs: Iterable = (), force: bool = False, shown: str | None = None) -> Path:
    """The resolved folder ``out`` if it may become an output folder, else :class:`OutputError` now (before any
    computation).

    ``inputs``: ``(what, path)`` of the files the run reads; ``out`` may not be or hold one of them. ``force``:
    accept an existing folder that holds files studio did not write (they are replaced with it). ``shown``: the
    path as the user wrote it (for the messages; default ``out``).
    """
    shown = str(out) if shown is None else shown
    out = Path(out)
    absolute = Path(os.path.abspath(out))
    probe = absolute.anchor  # the last existing ancestor (or out itself)
    for anc in reversed([absolute, *absolute.parents]):
        try:
            is_dir = anc.is_dir()
            exists = is_dir or anc.exists()
        except OSError as exc:
            raise OutputError(f"cannot use --out {shown!r}: {str(anc.parent)!r} cannot be read ({exc.strerror}); "
                              f"choose another --out") from None
        if not exists:
            break
        if not is_dir:
            raise OutputError(f"--out {shown!r} is a file, not a folder; give a folder path" if anc == absolute else
                              f"--out {shown!r} cannot be created: {str(anc)!r} is a file; choose another --out")
        if anc != absolute and not _accessible(anc, os.X_OK):
            raise OutputError(f"cannot use --out {shown!r}: {str(anc)!r} cannot be read (permission denied); "
                              f"choose another --out")
        probe = anc
    if probe != absolute and os.path.islink(absolute):
        raise OutputError(f"--out {shown!r} is a symbolic link to {os.readlink(absolute)!r}, which does not exist; "
                          f"give a folder path or remove the link")
    target = out.resolve()
    cwd = Path.cwd().resolve()
    if target == cwd or target in cwd.parents:
        raise OutputError(f"--out {shown!r} is the current folder or holds it; studio replaces its output folder "
                          f"as a whole, so pick a new sub-folder (e.g. --out out/NAME)")
    for what, path in inputs:
        if path is None:
            continue
        p = Path(path).resolve()
        if p == target or target in p.parents:
            verb = "is" if p == target else "holds"
            raise OutputError(f"--out {shown!r} {verb} {what} {str(path)!r}, an input of this run; studio "
                              f"replaces its output folder as a whole, so pick a folder that holds no input")
    parent = target.parent if probe == absolute else Path(probe)  # where the lock and the new folder go
    if not _accessible(parent, os.R_OK | os.X_OK):
        raise OutputError(f"cannot use --out {shown!r}: {str(parent)!r} cannot be read (permission denied); "
                          f"choose another --out")
    if not _accessible(parent, os.W_OK):
        raise OutputError(f"cannot write the output folder {shown!r}: {str(parent)!r} is not writable; "
                          f"choose another --out")
    if target.is_dir():
        if not _accessible(target, os.R_OK | os.W_OK | os.X_OK):
            raise OutputError(f"the output folder {shown!r} is read-only or unreadable; choose another --out")
        if not force:
            foreign = _foreign(target)
            if foreign:
                names = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
                raise OutputError(f"--out {shown!r}: the folder holds files studio did not write: {names}; pick a "
                                  f"new folder or --force")
    return target


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OverflowError:
        return False
    return True


class OutputFolder:
    """``with OutputFolder(out) as tmp:`` do the work and write into ``tmp``; on success ``tmp`` replaces ``out``.

    Construct and enter it *before* the work: the folder is checked (:func:`check_writable`) and locked then.

    Parameters
    ----------
    out : path
        The folder to publish.
    keep : callable, optional
        ``keep(path) -> bool`` for each entry of the existing ``out``: True carries it into the new folder
        (unless the new folder has an entry of that name).
    inputs : iterable of (what, path)
        The files the command reads; ``out`` may not be or hold one.
    force : bool
        Replace an existing folder even if it holds files studio did not write.
    command : str
        Recorded in the marker.
    """

    def __init__(self, out, *, keep: Callable[[Path], bool] | None = None, inputs: Iterable = (),
                 force: bool = False, command: str = ""):
        self.shown = str(out)
        self.inputs = tuple(inputs)
        self.force = force
        self.out = check_writable(out, inputs=self.inputs, force=force)
        self.keep = keep
        self.command = command
        self.tmp: Path | None = None
        self._lock: Path | None = None
        self._made: list = []  # ancestors this folder created (removed again if nothing is published)

    # ---------------------------------------------------------------------------------------- lock
    def _make_parent(self):
        parent = self.out.parent
        missing = [p for p in [parent, *parent.parents] if not p.exists()]
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create the output folder {self.shown!r}: {exc.strerror}; choose another "
                              f"--out") from None
        self._made = missing  # deepest first

    def _take_lock(self):
        lock = self.out.parent / f".{self.out.name}.lock"
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(lock.read_text().strip() or "0")
                except (OSError, ValueError):
                    pid = 0
                if pid and _alive(pid) and pid != os.getpid():
                    raise OutputError(f"the output folder {self.shown!r} is busy: another studio command (PID "
                                      f"{pid}) is writing it; wait for it or choose another --out (or remove "
                                      f"{str(lock)!r} if no studio command is running)") from None
                lock.unlink(missing_ok=True)  # stale: its writer is gone
                continue
            except OSError as exc:
                raise OutputError(f"cannot lock the output folder {self.shown!r}: {exc.strerror}") from None
            try:
                with os.fdopen(fd, "w") as fh:
                    fh.write(str(os.getpid()))
            except OSError as exc:
                lock.unlink(missing_ok=True)
                raise OutputError(f"cannot lock the output folder {self.shown!r}: {exc.strerror}") from None
            self._lock = lock
            return
        raise OutputError(f"cannot lock the output folder {self.shown!r}; remove {str(lock)!r} if no studio "
                          f"command is running")

    def _clean_leftovers(self):
        """Under the lock: remove the temporary folders of killed writers; put a previous output a killed
        publish had moved aside back under its own name (or remove it when a newer output is in place)."""
        olds = []
        for entry in self.out.parent.iterdir():
            m = _LEFTOVER.match(entry.name)
            if m is None or m["name"] != self.out.name:
                continue
            pid = int(m["tmp"] or m["old"] or 0)
            if not pid or (pid != os.getpid() and _alive(pid)):
                continue
            if m["tmp"]:
                shutil.rmtree(entry, ignore_errors=True)
            elif m["old"]:
                olds.append(entry)
        olds.sort(key=lambda p: p.stat().st_mtime, reverse=True)
        for i, old in enumerate(olds):
            if i == 0 and not self.out.exists():
                os.replace(old, self.out)  # a publish killed between its two renames: the previous output
            else:
                shutil.rmtree(old, ignore_errors=True)

    def __enter__(self) -> Path:
        self._make_parent()
        try:
            self._take_lock()
            try:
                self._clean_leftovers()
                self.out = check_writable(self.out, inputs=self.inputs, force=self.force,
                                          shown=self.shown)  # again, under the lock
                self.tmp = self.out.parent / f".{self.out.name}.tmp-{os.getpid()}"
                shutil.rmtree(self.tmp, ignore_errors=True)
                self.tmp.mkdir()
            except OSError as exc:
                raise OutputError(f"cannot prepare the output folder {self.shown!r}: {exc.strerror}; choose "
                                  f"another --out") from None
        except BaseException:
            self._release()
            self._unmake()
            raise
        return self.tmp

    def _release(self):
        if self._lock is not None:
            self._lock.unlink(missing_ok=True)
            self._lock = None

    def _unmake(self):
        for p in self._made:  # deepest first; only empty folders
            try:
                p.rmdir()
            except OSError:
                break
        self._made = []

    # ---------------------------------------------------------------------------------------- publish
    def _write_fault(self, exc: BaseException) -> OutputError | None:
        """An OSError of writing the output (full disk, quota, I/O, a file below ``tmp``) as an OutputError."""
        if not isinstance(exc, OSError):
            return None
        name = getattr(exc, "filename", None)
        below = False
        if name is not None and self.tmp is not None:
            try:
                below = Path(os.path.abspath(name)).is_relative_to(self.tmp)
            except (TypeError, ValueError):
                below = False
        if exc.errno not in _DISK_ERRNOS and not below:
            return None
        what = exc.strerror or str(exc) or type(exc).__name__
        where = f" ({Path(name).name})" if below else ""
        return OutputError(f"cannot write the output folder {self.shown!r}: {what}{where}; nothing was published "
                           f"and the previous output is unchanged")

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is not None:
                shutil.rmtree(self.tmp, ignore_errors=True)
                fault = self._write_fault(exc)
                if fault is not None:
                    raise fault from None
                return False
            try:
                self._publish()
            except BaseException:
                shutil.rmtree(self.tmp, ignore_errors=True)
                raise
        finally:
            self._release()
            if not self.out.exists():
                self._unmake()
        return False

    def _publish(self):
        out, tmp = self.out, self.tmp
        try:
            if out.is_dir() and self.keep is not None:
                for entry in out.iterdir():
                    if entry.name != MARKER and not (tmp / entry.name).exists() and self.keep(entry):
                        if entry.is_dir():
                            shutil.copytree(entry, tmp / entry.name)
                        else:
                            shutil.copy2(entry, tmp / entry.name)
            entries = sorted(e.name for e in tmp.iterdir() if e.name != MARKER)
            from .. import __version__

            (tmp / MARKER).write_text(json.dumps({"written_by": f"studio {__version__}", "command": self.command,
                                                  "entries": entries}, indent=1) + "\n")
        except OSError as exc:
            raise self._write_fault(exc) or OutputError(
                f"cannot write the output folder {self.shown!r}: {exc.strerror}; nothing was published and the "
                f"previous output is unchanged") from None
        if not out.is_dir():
            try:
                os.replace(tmp, out)
            except OSError as exc:
                raise OutputError(f"cannot publish the output folder {self.shown!r}: {exc.strerror}; nothing was "
                                  f"published") from None
            return
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        shutil.rmtree(old, ignore_errors=True)
        try:
            os.replace(out, old)
        except OSError as exc:
            raise OutputError(f"cannot publish the output folder {self.shown!r}: {exc.strerror}; the previous "
                              f"output is unchanged in {self.shown!r}") from None
        try:
            os.replace(tmp, out)
        except OSError as exc:
            try:
                os.replace(old, out)
                kept = f"the previous output is unchanged in {self.shown!r}"
            except OSError:
                kept = f"the previous output is in {str(old)!r}; rename it to {self.shown!r}"
            raise OutputError(f"cannot publish the output folder {self.shown!r}: {exc.strerror}; {kept}") from None
        shutil.rmtree(old, ignore_errors=True)


def file_digests(folder: str | Path, *, exclude: Sequence[str] = ("results.json",)) -> dict[str, str]:
    """``{relative path: sha256}`` of every file below ``folder`` (sorted), except ``exclude``."""
    folder = Path(folder)
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            rel = p.relative_to(folder).as_posix()
            if rel in exclude:
                continue
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out
