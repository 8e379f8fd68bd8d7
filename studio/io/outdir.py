"""Output folders that are complete or absent (every command that writes a folder uses :class:`OutputFolder`).

A command writes into a private temporary folder beside the target (``.NAME.tmp-PID``) and publishes it by
``rename`` when everything is written: readers see the previous complete folder or the new complete one,
never a mixture. A lock file (``.NAME.lock``, created with ``O_EXCL``, holding the writer's PID) makes a
second command into the same folder fail at once with :class:`~studio.errors.OutputError` (exit 2) instead
of interleaving; a lock left by a process that no longer exists is taken over. An error or Ctrl-C removes
the temporary folder and leaves the previous folder in place.

Files of the *other* command that shares a folder (``studio certify`` writes ``certificate.json`` beside
the run's ``results.json``) are carried over into the new folder only when the caller says they belong to
the same problem (``keep``); anything else of the old folder goes with it.

:func:`file_digests` lists the files of a folder with their SHA-256 (``results.json`` holds that list
under ``"files"``, written last).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from ..errors import OutputError

__all__ = ["OutputFolder", "file_digests", "check_writable"]


def check_writable(out) -> Path:
    """Raise :class:`OutputError` now (before any computation) if ``out`` cannot become an output folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {str(out)!r} is a file, not a folder; give a folder path")
    parent = out.resolve().parent
    probe = parent
    while not probe.exists():  # the first existing ancestor must be writable (folders are created below it)
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write the output folder {str(out)!r}: {str(probe)!r} is not writable; "
                          f"choose another --out")
    if out.is_dir() and not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"the output folder {str(out)!r} is read-only; choose another --out")
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


class OutputFolder:
    """``with OutputFolder(out) as tmp:`` write into ``tmp``; on success ``tmp`` replaces ``out``.

    Parameters
    ----------
    out : path
        The folder to publish.
    keep : callable, optional
        ``keep(path) -> bool`` for each entry of the existing ``out``: True carries it into the new folder
        (unless the new folder has an entry of that name).
    """

    def __init__(self, out, *, keep: Callable[[Path], bool] | None = None):
        self.out = check_writable(out)
        self.keep = keep
        self.tmp: Path | None = None
        self._lock: Path | None = None

    def _take_lock(self):
        parent = self.out.resolve().parent
        parent.mkdir(parents=True, exist_ok=True)
        lock = parent / f".{self.out.name}.lock"
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(lock.read_text().strip() or "0")
                except (OSError, ValueError):
                    pid = 0
                if pid and _alive(pid) and pid != os.getpid():
                    raise OutputError(f"the output folder {str(self.out)!r} is busy: another studio command (PID "
                                      f"{pid}) is writing it; wait for it or choose another --out") from None
                lock.unlink(missing_ok=True)  # stale: its writer is gone
                continue
            except OSError as exc:
                raise OutputError(f"cannot lock the output folder {str(self.out)!r}: {exc.strerror}") from None
            with os.fdopen(fd, "w") as fh:
                fh.write(str(os.getpid()))
            self._lock = lock
            return
        raise OutputError(f"cannot lock the output folder {str(self.out)!r}; remove {str(lock)!r} if no studio "
                          f"command is running")

    def __enter__(self) -> Path:
        self._take_lock()
        parent = self.out.resolve().parent
        self.tmp = parent / f".{self.out.name}.tmp-{os.getpid()}"
        shutil.rmtree(self.tmp, ignore_errors=True)
        try:
            self.tmp.mkdir()
        except OSError as exc:
            self._release()
            raise OutputError(f"cannot create {str(self.tmp)!r}: {exc.strerror}") from None
        return self.tmp

    def _release(self):
        if self._lock is not None:
            self._lock.unlink(missing_ok=True)
            self._lock = None

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is not None:
                shutil.rmtree(self.tmp, ignore_errors=True)
                return False
            self._publish()
        finally:
            self._release()
        return False

    def _publish(self):
        out, tmp = self.out, self.tmp
        if out.is_dir():
            if self.keep is not None:
                for entry in out.iterdir():
                    if not (tmp / entry.name).exists() and self.keep(entry):
                        if entry.is_dir():
                            shutil.copytree(entry, tmp / entry.name)
                        else:
                            shutil.copy2(entry, tmp / entry.name)
            old = out.resolve().parent / f".{out.name}.old-{os.getpid()}"
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)


def file_digests(folder, *, exclude=("results.json",)) -> dict:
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
