"""Checked input and output files: bounded reads, atomic writes, free space.

Every path check raises :class:`executor.errors.InputError` with one line naming the path,
what it is for and the problem (a NUL byte, a directory, a FIFO, a missing folder), so a
command can print it and exit 2 before any long work starts. Writes are atomic (a temporary
file in the same folder renamed over the target), reads are bounded and never block on a FIFO
or device.
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from executor.errors import InputError, one_line


def _path_errors(check: Callable[..., Any]) -> Callable[..., Any]:
    """Turn what the OS says about a strange path (a NUL byte, a name too long, a loop of
    symlinks) into :class:`InputError` naming it, instead of a traceback."""
    import functools

    @functools.wraps(check)
    def wrapper(path: Any, what: str = "input", *args: Any, **kwargs: Any) -> Any:
        text = os.fspath(path) if isinstance(path, str | os.PathLike) else str(path)
        shown = repr(text) if any(ord(c) < 32 for c in str(text)) else str(text)
        if "\0" in str(text):
            raise InputError(f"{shown}: {what}: a path cannot contain a NUL byte")
        try:
            return check(path, what, *args, **kwargs)
        except InputError:
            raise
        except (OSError, ValueError) as exc:
            problem = getattr(exc, "strerror", None) or one_line(exc)
            raise InputError(f"{shown}: {what}: {problem}") from None

    return wrapper


@_path_errors
def input_file(path: str | os.PathLike[str], what: str = "input",
               max_bytes: int | None = None) -> Path:
    """``path`` as a readable *regular* file (not a directory, FIFO or device), at most
    ``max_bytes`` long; raises :class:`InputError` otherwise, without reading it."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"{p}: {what}: no such file") from None
    except OSError as exc:
        raise InputError(f"{p}: {what}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{p}: {what}: is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{p}: {what}: not a regular file")
    if not os.access(p, os.R_OK):
        raise InputError(f"{p}: {what}: not readable")
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputError(f"{p}: {what}: {st.st_size} bytes, more than the {max_bytes} allowed")
    return p


def _check_parent_folder(p: Path, what: str) -> None:
    """The folder ``p`` would be created in exists, is a folder and is writable."""
    parent = p.parent if str(p.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{p}: {what}: {parent} is not a folder")
    if not parent.is_dir():
        raise InputError(f"{p}: {what}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{p}: {what}: folder {parent} is not writable")


@_path_errors
def output_file(path: str | os.PathLike[str], what: str = "output",
                overwrite: bool = True) -> Path:
    """Check, before any work, that ``path`` can be written as a file: its folder exists and is
    writable, it is not a directory (nor, unless ``overwrite``, an existing file). Creates
    nothing; raises :class:`InputError`."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: {what}: is a directory, give a file name")
    if p.exists():
        if not p.is_file():
            raise InputError(f"{p}: {what}: exists and is not a regular file")
        if not overwrite:
            raise InputError(f"{p}: {what}: already exists")
        if not os.access(p, os.W_OK):
            raise InputError(f"{p}: {what}: not writable")
        return p
    _check_parent_folder(p, what)
    return p


@_path_errors
def output_dir(path: str | os.PathLike[str], what: str = "output folder") -> Path:
    """Check that ``path`` is a writable directory or can be created as one (its parent exists
    and is writable). Creates nothing; raises :class:`InputError`."""
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise InputError(f"{p}: {what}: exists and is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(f"{p}: {what}: not writable")
        return p
    _check_parent_folder(p, what)
    return p


def read_input_file(path: str | os.PathLike[str], what: str = "input",
                    max_bytes: int | None = None) -> bytes:
    """The bytes of a regular file, checked as :func:`input_file` does *before* opening it, then
    opened non-blocking and checked again on the descriptor (so a FIFO or device swapped in
    meanwhile never blocks), at most ``max_bytes``; raises :class:`InputError`."""
    p = input_file(path, what, max_bytes)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(p, flags | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise InputError(f"{p}: {what}: {exc.strerror or exc}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError(f"{p}: {what}: not a regular file")
        chunks: list[bytes] = []
        size = 0
        while True:
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if max_bytes is not None and size > max_bytes:
                raise InputError(f"{p}: {what}: more than the {max_bytes} bytes allowed")
    except OSError as exc:
        raise InputError(f"{p}: {what}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def check_free_space(path: str | os.PathLike[str], needed_bytes: int, what: str = "output",
                     factor: float = 2.0) -> int:
    """Refuse to start writing ``path`` (a file, or a folder to write into) when its file
    system has less than ``factor`` × ``needed_bytes`` free; returns the free bytes. Raises
    :class:`InputError` ``flight.mcap: --log: 12.0 MiB free, less than 2 × the 40.0 MiB this
    needs``."""
    p = Path(path)
    folder = p if p.is_dir() else (p.parent if str(p.parent) else Path("."))
    try:
        st = os.statvfs(folder)
    except OSError as exc:
        raise InputError(f"{p}: {what}: cannot check free space: {exc.strerror or exc}") from None
    free = st.f_bavail * st.f_frsize
    if free < factor * needed_bytes:
        raise InputError(f"{p}: {what}: {_size(free)} free on its file system, less than "
                         f"{factor:g} × the {_size(needed_bytes)} this needs")
    return free


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


MCAP_MAGIC = b"\x89MCAP0\r\n"


def mcap_input(path: str | os.PathLike[str], what: str = "flight log or plan") -> Path:
    """``path`` as a readable regular file that starts with the MCAP magic (the check
    ``executor analyze`` makes before it imports anything heavy); :class:`InputError` with one
    line naming the file otherwise."""
    p = input_file(path, what)
    try:
        with p.open("rb") as stream:
            magic = stream.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise InputError(f"{p}: {what}: cannot read ({exc.strerror or exc})") from None
    if magic != MCAP_MAGIC:
        raise InputError(f"{p}: not a {what} file (not MCAP)")
    return p


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], what: str = "output") -> Iterator[Path]:
    """``with atomic_output(path) as tmp: write(tmp)``: :func:`planning.files.atomic_path` (the
    project's one atomic write: nothing half-written, on any error or Ctrl-C ``path`` is
    untouched) after the checks of :func:`output_file`."""
    from planning.files import atomic_path

    with atomic_path(output_file(path, what)) as tmp:
        yield tmp
