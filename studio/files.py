"""Guarded reading of every file the package takes in (problem files, targets, records, certificates,
models): a regular file, of bounded size, read with a bounded read.

Why one helper: a path that is a FIFO blocks ``open`` forever, a device such as ``/dev/zero`` never ends,
a folder or a socket fails with an OS message that names neither the file nor the fix, and a file of
10⁷ rows read whole ends with the kernel killing the process. :func:`open_regular` opens without
blocking (``O_NONBLOCK``), checks what the opened descriptor is (no race between a check and the open),
and refuses anything but a regular file, with a sentence that says what the path is. :func:`read_bytes`
then checks the size before reading and never reads more than the cap, even from a file that grows or
lies about its size (``/proc`` files report 0 bytes).

The module is in the lowest layer (beside :mod:`studio.errors`) because the readers live on several
layers: :mod:`studio.problem` (load), :mod:`studio.certificate`, and the readers of :mod:`studio.io`.
Each caller passes its own error class, so the message is of the family of the file read.
"""

from __future__ import annotations

import os
import stat

__all__ = ["MIB", "HEAD_BYTES", "describe", "open_regular", "read_bytes", "file_size"]

MIB = 1 << 20


def describe(mode: int) -> str:
    """What a file of this ``st_mode`` is, in words (for the messages)."""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def open_regular(path: str | os.PathLike, *, what: str, error: type[Exception], hint: str = "check the path") -> int:
    """A read-only descriptor of ``path``, which must be an existing regular file (symlinks followed).

    Raises ``error`` (a :class:`~studio.errors.StudioError` class) with a message that names ``what``
    (e.g. "target file") and the path: it does not exist, it is a folder / FIFO / device / socket, or
    it cannot be read (permissions). Never blocks: the file is opened with ``O_NONBLOCK`` and checked
    with ``fstat`` before anything is read.
    """
    name = str(path)
    try:
        st = os.stat(name)
    except FileNotFoundError:
        raise error(f"{what} {name!r} does not exist; {hint}") from None
    except OSError as exc:
        raise error(f"{what} {name!r} cannot be read: {exc.strerror or exc}; check the path and its "
                    f"permissions") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} {name!r} is {describe(st.st_mode)}, not a regular file; give the path of a file")
    try:
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{what} {name!r} cannot be read: {exc.strerror or exc}; check its permissions") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):  # replaced between the check and the open
        os.close(fd)
        raise error(f"{what} {name!r} is {describe(st.st_mode)}, not a regular file; give the path of a file")
    return fd


def _size_words(n: int) -> str:
    return f"{n / MIB:.1f} MiB" if n >= MIB else f"{n:,} bytes"


def file_size(path: str | os.PathLike, *, what: str, error: type[Exception], max_bytes: int,
              hint: str = "check the path", why: str = "") -> int:
    """The size in bytes of the regular file ``path``, refused (``error``) above ``max_bytes``; nothing read."""
    fd = open_regular(path, what=what, error=error, hint=hint)
    try:
        size = os.fstat(fd).st_size
    finally:
        os.close(fd)
    _check_size(path, size, what=what, error=error, max_bytes=max_bytes, why=why)
    return size


def _check_size(path, size, *, what, error, max_bytes, why):
    if size > max_bytes:
        raise error(f"{what} {str(path)!r} has {_size_words(size)}; at most {_size_words(max_bytes)} are read"
                    f"{' (' + why + ')' if why else ''}; check that this is the file meant, or cut it")


#: bytes read first when the cap depends on the head of the file (a CSV header, an RPC III header)
HEAD_BYTES = 64 * 1024


def read_bytes(path: str | os.PathLike, *, what: str, error: type[Exception], max_bytes: int,
               hint: str = "check the path", why: str = "") -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` (checked on the size before reading,
    and again on what was read: a file that grows or reports a false size is cut off and refused).

    ``max_bytes`` may be a function of the file's first :data:`HEAD_BYTES` bytes (the cap of a CSV
    depends on its number of columns): ``max_bytes(head) -> int``, which may itself raise ``error``.
    """
    fd = open_regular(path, what=what, error=error, hint=hint)
    try:
        chunks, total = [], 0
        if callable(max_bytes):
            head = _read(fd, HEAD_BYTES, path, what, error)
            chunks.append(head)
            total = len(head)
            max_bytes = int(max_bytes(head))
        _check_size(path, os.fstat(fd).st_size, what=what, error=error, max_bytes=max_bytes, why=why)
        while total <= max_bytes:
            chunk = _read(fd, min(max_bytes + 1 - total, 16 * MIB), path, what, error)
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    finally:
        os.close(fd)
    _check_size(path, total, what=what, error=error, max_bytes=max_bytes, why=why)
    return b"".join(chunks)


def _read(fd, n, path, what, error) -> bytes:
    try:
        return os.read(fd, n)
    except OSError as exc:
        raise error(f"{what} {str(path)!r} cannot be read: {exc.strerror or exc}") from None
