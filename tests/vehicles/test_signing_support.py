"""Signing as each autopilot supports it: a PX4 without signing told apart from a vehicle with
another key or none, named at its first unsigned heartbeat; ``keys clear`` (a zero-key
SETUP_SIGNING signed with the current key) and its check; pymavlink's verification in the safe
order. Every port comes from the OS (bind to port 0)."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest
from fake_vehicle import FakeVehicle, signing_now
from pymavlink.dialects.v20 import common as mavlink

from executor.cli.main import main as executor_main
from vehicles.driver import VehicleDriver
from vehicles.frames import Geodetic
from vehicles.link import LinkError
from vehicles.provision import ZERO_KEY, clear_signing, provision
from vehicles.signing import (
    BAD_SIGNATURE,
    NO_SIGNING_SUPPORT,
    SIGNATURE_OK,
    SignatureVerifier,
    SigningConfig,
    write_key,
)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _fake(**kwargs) -> tuple[FakeVehicle, str]:
    """A fake vehicle on OS-chosen ports and the URL the ground station listens on."""
    gcs = _free_udp_port()
    fake = FakeVehicle(gcs, bind_port=_free_udp_port(), **kwargs)
    return fake, f"udpin://127.0.0.1:{gcs}"


def test_provision_tells_a_px4_without_signing_from_a_vehicle_that_ignored_the_key() -> None:
    """PX4 (heartbeat autopilot 12) still unsigned after SETUP_SIGNING: "this autopilot has no
    MAVLink signing support" and what to do; another autopilot: "did not start signing"."""
    fake, url = _fake(heartbeat_hz=20.0, accept_setup_signing=False)
    with fake:
        px4 = provision(url, KEY, timeout=1.5, attempts=2)
    assert not px4.ok and px4.unsupported, px4.message
    assert NO_SIGNING_SUPPORT in px4.message and "still sends unsigned" in px4.message
    assert "without a signing key" in px4.message and "v1.18" in px4.message
    fake, url = _fake(heartbeat_hz=20.0, accept_setup_signing=False, autopilot=ARDUPILOT)
    with fake:
        other = provision(url, KEY, timeout=1.5, attempts=2)
    assert not other.ok and not other.unsupported
    assert "did not start signing: it still sends unsigned" in other.message


def test_keys_provision_says_so_for_a_px4_without_signing(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    key = tmp_path / "k"
    write_key(key, KEY)
    fake, url = _fake(heartbeat_hz=20.0, accept_setup_signing=False)
    with fake:
        code = executor_main(["keys", "provision", "--connect", url, "--key", str(key),
                              "--timeout", "1.5"])
    assert code == 1
    assert NO_SIGNING_SUPPORT in " ".join(capsys.readouterr().out.split())


def test_a_vehicle_that_answers_unsigned_is_named_at_its_first_heartbeats() -> None:
    """A keyed link drops the vehicle's unsigned heartbeats; connect names the vehicle once
    nothing verified within the grace after the first one (2 s: ~5 heartbeats of the fake at
    2 Hz) instead of waiting out its time-out (60 s here: ~120 heartbeats), and says what a
    PX4 can and cannot do."""
    fake, url = _fake(heartbeat_hz=2.0)
    with fake:
        drv = VehicleDriver("uav1", url, "px4", ORIGIN, signing=SigningConfig(KEY))
        try:
            with pytest.raises(LinkError) as err:
                drv.connect(60.0)
            sent = fake._n
            seen = drv.link.observed_signing()
        finally:
            drv.close()
    text = str(err.value)
    assert text.startswith("uav1: answers unsigned") and "it is a PX4" in text, text
    assert "before v1.18 has no MAVLink signing support" in text
    assert "executor keys provision" in text
    assert seen.unsigned_heartbeats >= 1 and seen.unsigned_autopilot == 12
    assert sent <= 12, sent


def test_a_spoofers_unsigned_heartbeats_do_not_cut_a_signed_vehicle_off() -> None:
    """Unsigned heartbeats with the vehicle's system id from another address, before and
    while the signed vehicle talks: the keyed link connects to the vehicle."""
    fake, url = _fake(heartbeat_hz=1.0, key=KEY)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = ("127.0.0.1", int(url.rsplit(":", 1)[1]))
    stop = threading.Event()

    def spam() -> None:
        while not stop.is_set():
            spoof.sendto(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav), gcs)
            stop.wait(0.05)

    drv = VehicleDriver("uav1", url, "px4", ORIGIN, signing=SigningConfig(KEY))
    drv.open()
    spammer = threading.Thread(target=spam, daemon=True)
    spammer.start()
    try:
        # the spoofer is heard first (before the vehicle pins the link)
        for _ in range(400):
            if drv.link.observed_signing().unsigned_heartbeats:
                break
            time.sleep(0.01)
        assert drv.link.observed_signing().unsigned_heartbeats > 0
        with fake:
            drv.connect(10.0)
            assert drv.signed and drv.signing_problem() is None
    finally:
        stop.set()
        spammer.join(1.0)
        spoof.close()
        drv.close()


def test_an_unsigned_ardupilot_is_told_to_take_the_key() -> None:
    fake, url = _fake(heartbeat_hz=5.0, autopilot=ARDUPILOT)
    with fake:
        drv = VehicleDriver("uav2", url, "px4", ORIGIN, signing=SigningConfig(KEY))
        try:
            with pytest.raises(LinkError) as err:
                drv.connect(60.0)
        finally:
            drv.close()
    text = str(err.value)
    assert "give it the key with `executor keys provision`" in text and "PX4" not in text


def test_clear_signing_with_the_current_key() -> None:
    """A signed zero-key SETUP_SIGNING clears the key (as ArduPilot's GCS_Signing.cpp takes
    it); the vehicle's messages then come unsigned, which clear_signing checks."""
    fake, url = _fake(heartbeat_hz=20.0, key=KEY)
    with fake:
        result = clear_signing(url, KEY, timeout=3.0)
        assert result.ok and not result.already, result.message
        assert "no longer signs" in result.message and fake.key is None
        (msg,) = fake.setup_signing_seen
        assert bytes(msg.secret_key) == ZERO_KEY and msg.initial_timestamp == 0
        again = clear_signing(url, KEY, timeout=3.0)
    assert again.ok and again.already and "does not sign" in again.message


def test_clear_signing_refuses_another_key_and_an_armed_vehicle() -> None:
    fake, url = _fake(heartbeat_hz=20.0, key=OTHER_KEY)
    with fake:
        other = clear_signing(url, KEY, timeout=1.5)
    assert not other.ok and "another key" in other.message and fake.key == OTHER_KEY
    fake, url = _fake(heartbeat_hz=20.0, key=KEY, base_mode=1 | 128)
    with fake:
        armed = clear_signing(url, KEY, timeout=3.0)
    assert not armed.ok and "armed" in armed.message and fake.key == KEY
    assert not fake.setup_signing_seen


def test_clear_signing_reports_a_vehicle_that_keeps_signing() -> None:
    fake, url = _fake(heartbeat_hz=20.0, key=KEY, accept_setup_signing=False)
    with fake:
        result = clear_signing(url, KEY, timeout=1.5, attempts=2)
    assert not result.ok and "still signs" in result.message and fake.key == KEY


def test_keys_clear_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = tmp_path / "k"
    write_key(key, KEY)
    fake, url = _fake(heartbeat_hz=20.0, key=KEY)
    with fake:
        code = executor_main(["keys", "clear", "--connect", url, "--key", str(key),
                              "--timeout", "3"])
        assert code == 0 and fake.key is None
    assert "no longer signs" in capsys.readouterr().out
    fake, url = _fake(heartbeat_hz=20.0, key=OTHER_KEY)
    with fake:
        code = executor_main(["keys", "clear", "--connect", url, "--key", str(key),
                              "--timeout", "1.5"])
    assert code == 1
    capsys.readouterr()
    assert executor_main(["keys", "clear", "--connect", "udpin://[::1:1", "--key",
                          str(key)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--connect" in err


def _signed_frame(key: bytes, timestamp: int, seq: int = 0) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = timestamp
    mav.seq = seq
    return bytes(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav))


def test_the_verifier_is_pymavlinks_and_a_forgery_moves_no_timestamp() -> None:
    """The verifier keeps pymavlink's own stream table; a frame signed with another key and a
    timestamp far ahead leaves both the stream's and our timestamp where they were."""
    v = SignatureVerifier(KEY)
    now = signing_now()
    assert v.check(_signed_frame(KEY, now), 1, 1) == SIGNATURE_OK
    assert v.streams[(0, 1, 1)] == now and v._mav.signing.stream_timestamps is v.streams
    assert v.check(_signed_frame(OTHER_KEY, now + 10**9), 1, 1) == BAD_SIGNATURE
    # the stream keeps its timestamp, ours follows the wall clock, not the forgery
    assert v.streams[(0, 1, 1)] == now and v.last_timestamp < now + 10**8
    assert v.check(_signed_frame(OTHER_KEY, now + 10**9), 2, 1) == BAD_SIGNATURE
    assert (0, 2, 1) not in v.streams
