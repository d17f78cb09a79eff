"""sitl_mock.fleet_lock: parallel test workers share a budget of simulated vehicles (the
default 6: a three-vehicle flight on each of two workers; the tests of waiting use a budget
of 4: never two three-vehicle flights at once, a test of one vehicle beside one)."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys

import pytest

from sitl_mock import fleet_lock
from sitl_mock.fleet_lock import ENV_HELD, ENV_LOCK, ENV_SLOTS

CHILD = ("import sys\n"
         "from sitl_mock import fleet_lock\n"
         "took = fleet_lock.acquire(int(sys.argv[1]))\n"
         "print('got', took, flush=True)\n"
         "fleet_lock.release() if took else None\n")


@pytest.fixture
def prefix(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_LOCK, str(tmp_path / "fleets"))
    monkeypatch.delenv(ENV_HELD, raising=False)
    monkeypatch.setenv(ENV_SLOTS, "4")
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


def _child(env: dict, vehicles: int = 3) -> subprocess.Popen:
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(env, PYTHONPATH=root + os.pathsep + env.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", CHILD, str(vehicles)], env=env,
                            stdout=subprocess.PIPE, text=True)


def _other_worker() -> dict:
    return {k: v for k, v in os.environ.items() if k != ENV_HELD}


def test_unset_locks_nothing(monkeypatch) -> None:
    monkeypatch.delenv(ENV_LOCK, raising=False)
    assert fleet_lock.acquire() is False


def test_the_slots_are_held_reentrantly_until_the_last_release(prefix) -> None:
    assert fleet_lock.acquire(3) and fleet_lock.acquire(3)
    slots = [f"{prefix}.{i}" for i in range(3)]
    assert not _slot_busy(f"{prefix}.3")
    assert all(_slot_busy(s) for s in slots) and os.environ.get(ENV_HELD)
    fleet_lock.release()
    assert all(_slot_busy(s) for s in slots)
    fleet_lock.release()
    assert not any(_slot_busy(s) for s in slots) and not os.environ.get(ENV_HELD)


def test_by_default_two_three_vehicle_flights_fly_at_once_a_third_waits(prefix,
                                                                       monkeypatch) -> None:
    monkeypatch.delenv(ENV_SLOTS)
    assert fleet_lock.acquire(3)
    out, _ = _child(_other_worker(), 3).communicate(timeout=60)  # 3 + 3 <= 6
    assert out.strip() == "got True"
    child = _child(_other_worker(), 4)  # 3 + 4 > 6
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.communicate(timeout=1.0)
    finally:
        fleet_lock.release()
    out, _ = child.communicate(timeout=60)
    assert out.strip() == "got True"


def test_another_worker_waits_until_the_slots_are_given_back(prefix) -> None:
    assert fleet_lock.acquire(3)
    child = _child(_other_worker(), 3)  # a second three-vehicle flight waits for ours
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.communicate(timeout=1.0)  # it waits while we fly
    finally:
        fleet_lock.release()
    out, _ = child.communicate(timeout=60)
    assert out.strip() == "got True"


def test_small_fleets_fly_side_by_side_a_big_one_waits(prefix) -> None:
    assert fleet_lock.acquire(1)
    out, _ = _child(_other_worker(), 3).communicate(timeout=60)  # 1 + 3 <= 4
    assert out.strip() == "got True"
    child = _child(_other_worker(), 4)  # 1 + 4 > 4: waits, holding none of the slots
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.communicate(timeout=1.0)
        # so the three others are still there for a three-vehicle flight
        out, _ = _child(_other_worker(), 3).communicate(timeout=60)
        assert out.strip() == "got True"
        assert child.poll() is None
    finally:
        fleet_lock.release()
    out, _ = child.communicate(timeout=60)
    assert out.strip() == "got True"


def test_the_budget_is_set_in_vehicles(prefix, monkeypatch) -> None:
    monkeypatch.setenv(ENV_SLOTS, "6")  # two three-vehicle flights at once
    assert fleet_lock.acquire(3)
    out, _ = _child(_other_worker(), 3).communicate(timeout=60)
    assert out.strip() == "got True"
    fleet_lock.release()


def test_a_child_of_the_holder_does_not_wait_for_its_parent(prefix) -> None:
    assert fleet_lock.acquire(3)
    out, _ = _child(dict(os.environ)).communicate(timeout=60)  # inherits ENV_HELD
    assert out.strip() == "got False"
    fleet_lock.release()


def test_slots_never_given_back_delay_but_do_not_hang(prefix, monkeypatch) -> None:
    fd = os.open(f"{prefix}.0", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a leaked fleet of another worker
    monkeypatch.setattr(fleet_lock, "WAIT_S", 0.2)
    try:
        assert fleet_lock.acquire(3)  # gave up waiting: flies anyway
        fleet_lock.release()
        assert not _slot_busy(f"{prefix}.1")  # and kept none of the others
    finally:
        os.close(fd)
