"""Removing signing end to end: ``executor keys provision`` then ``executor keys clear`` on an
ArduPilot mock (a zero-key SETUP_SIGNING signed with the current key, as ArduPilot's
GCS_Signing.cpp takes it), after which an unkeyed ground station talks to the vehicle; a PX4
mock (as PX4 main: no SETUP_SIGNING handler) is told apart as one that cannot sign."""

from __future__ import annotations

import subprocess
import sys

import pytest
from interop import connect, fleet, specs

from vehicles.signing import SigningConfig


def executor(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "executor", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("flavour", ["ardupilot"])
def test_keys_clear_removes_signing_from_a_mock(tmp_path, flavour: str) -> None:
    key = tmp_path / "uav1.key"
    assert executor("keys", "new", str(key)).returncode == 0
    config = SigningConfig.from_file(key)
    with fleet(specs(1, flavour), state_dir=tmp_path / "state") as f:
        url = f.urls[0]
        r = executor("keys", "provision", "--connect", url, "--key", str(key), "--timeout", "20")
        assert r.returncode == 0, r.stdout + r.stderr
        r = executor("keys", "clear", "--connect", url, "--key", str(key), "--timeout", "20")
        assert r.returncode == 0, r.stdout + r.stderr
        assert "no longer signs" in r.stdout and config.fingerprint in r.stdout
        drv = connect(url, flavour, vehicle_id="uav1")
        try:
            seen = drv.link.observed_signing()
            assert drv.signing_problem() is None and seen.unsigned and not seen.signed
        finally:
            drv.close()
        # clearing again: nothing to clear
        r = executor("keys", "clear", "--connect", url, "--key", str(key), "--timeout", "10")
        assert r.returncode == 0 and "nothing to clear" in r.stdout, r.stdout + r.stderr


def test_provisioning_a_px4_says_it_has_no_signing_support(tmp_path) -> None:
    key = tmp_path / "uav1.key"
    assert executor("keys", "new", str(key)).returncode == 0
    with fleet(specs(1, "px4"), state_dir=tmp_path / "state") as f:
        r = executor("keys", "provision", "--connect", f.urls[0], "--key", str(key),
                     "--timeout", "20")
    out = r.stdout + r.stderr
    assert r.returncode != 0 and "no MAVLink signing support" in out, out
