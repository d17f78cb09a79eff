"""MAVLink 2 signing end to end (issue 11): ``executor keys``, ``executor sitl --signing-key``,
signed and unsigned VehicleDrivers, provisioning a mock that then keeps its key."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest
from interop import PX4_BANK, WAIT, connect, fleet, specs, wait_for
from ports import free_block

from vehicles.autopilots import CommandError
from vehicles.signing import SigningConfig, fingerprint, read_key


def executor(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "executor", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_signed_fleet_flies_signed_commands_and_refuses_an_unsigned_driver(tmp_path):
    key = tmp_path / "fleet.key"
    r = executor("keys", "new", str(key))
    assert r.returncode == 0, r.stderr
    fp = fingerprint(read_key(key))
    assert fp in r.stdout and oct(key.stat().st_mode & 0o777) == "0o600"
    base = free_block(2, PX4_BANK)
    proc = subprocess.Popen(
        [sys.executable, "-m", "executor", "sitl", "--count", "2", "--signing-key", str(key),
         "--base-port", str(base), "--speedup", "3", "--ready-delay", "1",
         "--state-dir", str(tmp_path / "state")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline() for _ in range(3)]
        assert "2 vehicle(s) up" in lines[2], (lines, proc.stderr.read() if proc.poll() else "")
        urls = [ln.split()[3] for ln in lines[:2]]
        assert all(f"signed {fp}" in ln for ln in lines[:2]), lines
        signed = connect(urls[0], "px4", vehicle_id="uav1",
                         signing=SigningConfig.from_file(key))
        unsigned = connect(urls[1], "px4", vehicle_id="uav2", origin=False)
        try:
            assert signed.signed and signed.signing_problem() is None
            wait_for(lambda: signed.state().mode == "AUTO.LOITER", "uav1 in Hold")
            res = signed.arm()  # a signed command is obeyed
            assert res.accepted
            wait_for(lambda: signed.state().armed, "uav1 armed (heartbeat)")
            signed.disarm()
            # the unsigned driver hears the vehicle (it signs everything it sends) but its
            # commands are dropped: the link says so, naming the vehicle, and the arm fails
            problem = wait_for(unsigned.signing_problem, "a signing problem for uav2")
            assert problem.startswith("uav2: ") and "signs" in problem
            with pytest.raises(CommandError) as err:
                unsigned.arm()
            assert "uav2" in str(err.value) and "key" in str(err.value)
            assert not unsigned.state().armed
        finally:
            signed.close()
            unsigned.close()
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=WAIT) == 0
        proc.stdout.close()
        proc.stderr.close()


def test_provisioned_mock_signs_and_keeps_its_key_across_a_restart(tmp_path):
    key = tmp_path / "uav1.key"
    assert executor("keys", "new", str(key)).returncode == 0
    config = SigningConfig.from_file(key)
    state = tmp_path / "state"
    vs = specs(1, "ardupilot")
    with fleet(vs, state_dir=state) as f:
        port = f.base_port
        assert f.signing_fingerprint(0) is None  # unsigned to begin with
        url = f.urls[0]
        r = executor("keys", "provision", "--connect", url, "--key", str(key), "--timeout", "20")
        assert r.returncode == 0, r.stdout + r.stderr
        assert "now signs" in r.stdout and config.fingerprint in r.stdout
        drv = connect(url, "ardupilot", signing=config)
        try:
            assert drv.signed and drv.signing_problem() is None
        finally:
            drv.close()
    # a restart of the vehicle (same ports and state file, no key given): it still signs
    with fleet(vs, state_dir=state, base_port=port) as f:
        assert f.signing_fingerprint(0) == config.fingerprint
        drv = connect(f.urls[0], "ardupilot", signing=config)
        try:
            assert drv.signed
            drv.set_mode("GUIDED")  # and obeys signed commands
            wait_for(lambda: drv.state().mode == "GUIDED", "GUIDED")
        finally:
            drv.close()
        # a ground station without the key is named at once
        drv = connect(f.urls[0], "ardupilot", vehicle_id="uav9", origin=False)
        try:
            assert wait_for(drv.signing_problem, "a signing problem").startswith("uav9: ")
        finally:
            drv.close()
