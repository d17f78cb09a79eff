"""planning.files: the one atomic write and the one bounded read."""

from __future__ import annotations

import os
import stat

import pytest

from planning.files import FileProblem, atomic_open, atomic_path, atomic_write, read_bounded


def test_atomic_write_replaces_whole_or_not_at_all(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    atomic_write(target, "new text")
    assert target.read_text() == "new text"
    with pytest.raises(RuntimeError), atomic_open(target, "w") as f:
        f.write("half")
        raise RuntimeError("boom")
    assert target.read_text() == "new text"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temporary file left


def test_atomic_path_permissions_and_parents(tmp_path):
    target = tmp_path / "a" / "b" / "key"
    with atomic_path(target, perms=0o600, mkdir=True) as tmp:
        tmp.write_bytes(b"secret")
    assert target.read_bytes() == b"secret"
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o600
    umask = os.umask(0)
    os.umask(umask)
    plain = atomic_write(tmp_path / "plain", b"x")
    assert stat.S_IMODE(os.stat(plain).st_mode) == 0o666 & ~umask


def test_atomic_open_refuses_append(tmp_path):
    with pytest.raises(ValueError, match="whole file"), atomic_open(tmp_path / "x", "a"):
        pass


def test_read_bounded(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_bytes(b"x" * 100)
    assert read_bounded(path, 100) == b"x" * 100
    with pytest.raises(FileProblem, match="100 bytes: a mission file may have at most 99 bytes"):
        read_bounded(path, 99, what="mission file")
    with pytest.raises(FileProblem, match="is a directory, not a file"):
        read_bounded(tmp_path, 10)
    with pytest.raises(FileProblem, match="no such file"):
        read_bounded(tmp_path / "nope", 10)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(FileProblem, match="not a regular file"):
        read_bounded(fifo, 10)  # refused without blocking
    with pytest.raises(FileProblem, match="not a regular file"):
        read_bounded("/dev/zero", 10)
    err = pytest.raises(FileProblem, read_bounded, tmp_path / "nope", 1).value
    assert str(err) == f"{tmp_path / 'nope'}: cannot read: no such file" and "\n" not in str(err)
