"""Files: the project's one atomic write and one bounded read (every room may import this).

Atomic write: the data go to a temporary file in the target's folder (same file system), are
flushed and fsync'ed, given their final permissions, and renamed over the target with
``os.replace`` only when everything succeeded; on any error — Ctrl-C included — the temporary
file is removed and the target is untouched (old content or absent, never half-written).

* ``with atomic_path(path) as tmp: library.save(tmp)`` — for writers that want a path;
* ``with atomic_open(path, "w") as f: f.write(text)`` — a file object (``"wb"`` or ``"w"``);
* ``atomic_write(path, data)`` — bytes or text at once.

``perms`` is the final mode (default ``0o666 & ~umask``, what ``open`` would give; keys and
other secrets pass ``0o600``); ``mkdir`` creates missing parent folders (``dir_perms``).

Bounded read: :func:`read_bounded` returns the bytes of a *regular* file of at most
``max_bytes`` without ever blocking on a FIFO or opening a device: it stats the path, opens it
non-blocking, fstats what it opened (the path may have been swapped between the two), and
reads at most ``max_bytes + 1`` bytes. Every problem is a :class:`FileProblem` whose text is
one line ("no such file", "is a directory, not a mission file", "… bytes: a mission file may
have at most …").
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["FileProblem", "atomic_open", "atomic_path", "atomic_write", "read_bounded",
           "format_bytes"]


class FileProblem(ValueError):
    """A file that cannot be read (or written); ``problem`` is one line without the path,
    ``str()`` is ``PATH: problem``."""

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path = str(path)
        self.problem = " ".join(str(problem).split())
        super().__init__(f"{self.path}: {self.problem}")


def format_bytes(n: float) -> str:
    """1024-based size for messages: ``512 B``, ``1 MiB``, ``1.5 GiB``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            if unit == "B" or float(n).is_integer():
                return f"{n:.0f} {unit}"
            return f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"  # pragma: no cover - the loop returns


def _umask_perms() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, perms: int | None = None, mkdir: bool = False,
                dir_perms: int = 0o777) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` (see the module
    docstring), on any exception it is removed and the exception propagates."""
    target = Path(path)
    if mkdir:
        target.parent.mkdir(parents=True, exist_ok=True, mode=dir_perms)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                               dir=str(target.parent) if str(target.parent) else ".")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as stream:  # what the writer left, on disk before the rename
            os.fsync(stream.fileno())
        os.chmod(tmp, _umask_perms() if perms is None else perms)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb", *, perms: int | None = None,
                mkdir: bool = False, encoding: str = "utf-8") -> Iterator[IO[Any]]:
    """``with atomic_open(path, "w") as f: …``: a file object on the temporary file."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes a whole file: mode 'w' or 'wb', not {mode!r}")
    with atomic_path(path, perms=perms, mkdir=mkdir) as tmp:
        with open(tmp, mode, **({} if "b" in mode else {"encoding": encoding})) as stream:
            yield stream


def atomic_write(path: str | os.PathLike[str], data: bytes | str, *, perms: int | None = None,
                 mkdir: bool = False) -> Path:
    """Write ``data`` (bytes, or text as UTF-8) to ``path`` atomically; returns the path."""
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    with atomic_open(path, "wb", perms=perms, mkdir=mkdir) as stream:
        stream.write(raw)
    return Path(path)


def read_bounded(path: str | os.PathLike[str], max_bytes: int, *, what: str = "file") -> bytes:
    """The bytes of the regular file ``path`` if it has at most ``max_bytes``; otherwise
    :class:`FileProblem` (``what`` names the file in the message, e.g. "mission file")."""
    name = os.fspath(path)
    try:
        st = os.stat(name)
    except FileNotFoundError:
        raise FileProblem(name, "cannot read: no such file") from None
    except OSError as exc:
        raise FileProblem(name, f"cannot read: {exc.strerror or exc}") from None
    fd = -1
    try:
        for attempt in range(2):  # the stat before opening, the fstat of what was opened
            if stat.S_ISDIR(st.st_mode):
                raise FileProblem(name, f"is a directory, not a {what}")
            if not stat.S_ISREG(st.st_mode):
                raise FileProblem(name, f"not a regular file (a FIFO, device or socket); give "
                                  f"a {what}")
            if st.st_size > max_bytes:
                raise FileProblem(name, f"{st.st_size:,} bytes: a {what} may have at most "
                                  f"{max_bytes:,} bytes ({format_bytes(max_bytes)})")
            if attempt:
                break
            try:
                fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)
                             | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0))
                st = os.fstat(fd)
            except OSError as exc:
                raise FileProblem(name, f"cannot read: {exc.strerror or exc}") from None
        chunks, size = [], 0
        try:
            while size <= max_bytes:
                chunk = os.read(fd, min(1 << 16, max_bytes + 1 - size))
                if not chunk:
                    break
                chunks.append(chunk)
                size += len(chunk)
        except OSError as exc:
            raise FileProblem(name, f"cannot read: {exc.strerror or exc}") from None
    finally:
        if fd >= 0:
            os.close(fd)
    if size > max_bytes:
        raise FileProblem(name, f"more than {max_bytes:,} bytes: a {what} may have at most "
                          f"{format_bytes(max_bytes)}")
    return b"".join(chunks)
