"""Lockstep between mock vehicles and the ground station (sitl_mock.lockstep, the executor's
Clock in lockstep)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from executor.flight.clock import Clock
from sitl_mock.lockstep import STATION, VEHICLE, Lockstep, LockstepError, create_file

K = 5.0


@pytest.fixture
def path():
    p = create_file(K)
    yield p
    p.unlink(missing_ok=True)


def test_a_station_holds_for_the_slowest_vehicle_and_the_held_time_is_slip(path) -> None:
    fast, slow = Lockstep(path, VEHICLE), Lockstep(path, VEHICLE)
    clock = Clock(K, Lockstep(path, STATION))
    try:
        b = time.monotonic()
        fast.publish(b + 10.0)
        slow.publish(b)  # slow has reached schedule position b and no further
        time.sleep(0.1)
        t1 = clock.now()
        time.sleep(0.1)
        assert clock.now() == pytest.approx(t1, abs=1e-9)  # held, not creeping
        lead = clock.lockstep.lead / K
        assert clock.lockstep.bound() == pytest.approx(b + lead)
        # the slow vehicle moves on: the clock follows at K x wall from where it was held
        slow.publish(time.monotonic() + 10.0)
        time.sleep(0.05)
        t2 = clock.now()
        assert 0.05 * K * 0.8 < t2 - t1 < 0.2 * K, (t1, t2)
        assert clock.slip > 0.15
    finally:
        clock.close()
        fast.close()
        slow.close()


def test_vehicles_are_held_by_a_silent_station_and_run_free_without_one(path) -> None:
    vehicle = Lockstep(path, VEHICLE)
    assert vehicle.bound() == math.inf  # no station yet: free
    station = Lockstep(path, STATION)
    try:
        b = time.monotonic()
        station.publish(b)
        vehicle._checked = -math.inf  # look at the slots now
        assert vehicle.bound() == pytest.approx(b + station.lead / K)
        station.close()  # a station that leaves frees the vehicles at once
        vehicle._checked = -math.inf
        assert vehicle.bound() == math.inf
    finally:
        vehicle.close()


def _member(path, role: int) -> subprocess.Popen:
    code = ("import sys, time; from sitl_mock.lockstep import Lockstep; "
            f"m = Lockstep(sys.argv[1], {role}); m.publish(time.monotonic() - 100.0); "
            "print('up', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert proc.stdout is not None and proc.stdout.readline().strip() == "up"
    return proc


def _wait_state(pid: int, state: bytes) -> None:
    """Until /proc says the process is in ``state`` (a signal is delivered asynchronously)."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
        if stat[stat.rfind(b")") + 2:][:1] == state:
            return
        time.sleep(0.01)
    raise AssertionError(f"process {pid} never reached state {state!r}")


def test_a_stopped_or_dead_vehicle_no_longer_holds_the_station(path) -> None:
    """A SIGSTOPped mock (a link-loss test) or a killed one must not freeze the ground station:
    it is left out at once, and a resumed one that is far behind runs free."""
    proc = _member(path, VEHICLE)
    station = Lockstep(path, STATION)
    try:
        station._checked = -math.inf
        assert station.bound() < time.monotonic() - 50.0  # held by the laggard
        os.kill(proc.pid, signal.SIGSTOP)
        _wait_state(proc.pid, b"T")
        station._checked = -math.inf
        assert station.bound() == math.inf
        station.publish(time.monotonic())
        os.kill(proc.pid, signal.SIGCONT)
        _wait_state(proc.pid, b"S")
        station._checked = -math.inf
        assert station.bound() == math.inf  # resumed but 100 s behind: it runs free
        proc.kill()
        proc.wait(timeout=5)
        station._checked = -math.inf
        assert station.bound() == math.inf
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        station.close()


def test_the_clock_never_runs_backwards_across_threads_while_held(path) -> None:
    vehicle = Lockstep(path, VEHICLE)
    clock = Clock(K, Lockstep(path, STATION))
    stop = threading.Event()
    back: list[tuple[float, float]] = []

    def reader() -> None:
        last = -math.inf
        while not stop.is_set():
            t = clock.now()
            if t < last:
                back.append((last, t))
            last = t

    def vehicle_loop() -> None:  # progresses in bursts, holding the clock in between
        while not stop.is_set():
            vehicle.publish(time.monotonic())
            time.sleep(0.003)
            time.sleep(0.02)

    threads = [threading.Thread(target=reader) for _ in range(3)]
    threads.append(threading.Thread(target=vehicle_loop))
    for th in threads:
        th.start()
    time.sleep(0.5)
    stop.set()
    for th in threads:
        th.join()
    clock.close()
    vehicle.close()
    assert not back, back[:3]
    assert clock.slip > 0.0


def test_wait_until_a_tick_the_clock_is_capped_at_returns(path) -> None:
    """The streamer's cap holds the clock at its next tick: waiting for exactly that tick must
    return (b + t/K rounds), and the clock then moves on to the next."""
    clock = Clock(K, Lockstep(path, STATION))
    try:
        sent = [-1]
        c0 = clock.now() + 0.01
        clock.progress_cap = lambda: c0 + (sent[0] + 1) * 0.05
        for j in range(10):
            assert clock.wait_until(c0 + j * 0.05)
            assert clock.now() <= c0 + (j + 1) * 0.05 + 1e-6
            sent[0] = j
    finally:
        clock.close()


def test_a_poll_holds_the_clock_until_the_polling_thread_has_woken(path) -> None:
    clock = Clock(K, Lockstep(path, STATION))
    seen: list[float] = []
    try:
        target = clock.now() + 0.01 * K
        clock.poll(0.01)
        seen.append(clock.now())
        assert seen[0] >= target - 1e-6
    finally:
        clock.close()


def test_a_bad_lockstep_file_is_one_line(tmp_path) -> None:
    bad = tmp_path / "nope"
    bad.write_bytes(b"x" * 10)
    with pytest.raises(LockstepError, match="not a lockstep file"):
        Lockstep(bad, VEHICLE)
    with pytest.raises(LockstepError, match="cannot open"):
        Lockstep(tmp_path / "missing", VEHICLE)
