"""sitl_mock.fleet_lock: parallel test workers take turns to fly their real-time mock fleets."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys

import pytest

from sitl_mock import fleet_lock
from sitl_mock.fleet_lock import ENV_HELD, ENV_LOCK, ENV_SLOTS

CHILD = ("from sitl_mock import fleet_lock\n"
         "took = fleet_lock.acquire()\n"
         "print('got', took, flush=True)\n"
         "fleet_lock.release() if took else None\n")


@pytest.fixture
def prefix(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_LOCK, str(tmp_path / "fleets"))
    monkeypatch.delenv(ENV_HELD, raising=False)
    monkeypatch.delenv(ENV_SLOTS, raising=False)
    yield tmp_path / "fleets"
    while fleet_lock._depth:
        fleet_lock.release()


def _slot_busy(path) -> bool:
    fd = os.open(path, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def _child(env: dict) -> subprocess.Popen:
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(env, PYTHONPATH=root + os.pathsep + env.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE,
                            text=True)


def test_unset_locks_nothing(monkeypatch) -> None:
    monkeypatch.delenv(ENV_LOCK, raising=False)
    assert fleet_lock.acquire() is False


def test_the_slot_is_held_reentrantly_until_the_last_release(prefix) -> None:
    assert fleet_lock.acquire() and fleet_lock.acquire()
    slot = f"{prefix}.0"
    assert _slot_busy(slot) and os.environ.get(ENV_HELD)
    fleet_lock.release()
    assert _slot_busy(slot)
    fleet_lock.release()
    assert not _slot_busy(slot) and not os.environ.get(ENV_HELD)


def test_another_worker_waits_until_the_slot_is_given_back(prefix) -> None:
    assert fleet_lock.acquire()
    other = {k: v for k, v in os.environ.items() if k != ENV_HELD}  # another worker's env
    child = _child(other)
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.communicate(timeout=1.0)  # it waits while we fly
    finally:
        fleet_lock.release()
    out, _ = child.communicate(timeout=60)
    assert out.strip() == "got True"


def test_a_second_slot_lets_two_fleets_fly_at_once(prefix, monkeypatch) -> None:
    monkeypatch.setenv(ENV_SLOTS, "2")
    assert fleet_lock.acquire()
    other = {k: v for k, v in os.environ.items() if k != ENV_HELD}
    out, _ = _child(other).communicate(timeout=60)
    assert out.strip() == "got True"
    fleet_lock.release()


def test_a_child_of_the_holder_does_not_wait_for_its_parent(prefix) -> None:
    assert fleet_lock.acquire()
    out, _ = _child(dict(os.environ)).communicate(timeout=60)  # inherits ENV_HELD
    assert out.strip() == "got False"
    fleet_lock.release()


def test_a_slot_never_given_back_delays_but_does_not_hang(prefix, monkeypatch) -> None:
    fd = os.open(f"{prefix}.0", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a leaked fleet of another worker
    monkeypatch.setattr(fleet_lock, "WAIT_S", 0.2)
    try:
        assert fleet_lock.acquire()  # gave up waiting: flies anyway
        fleet_lock.release()
    finally:
        os.close(fd)
