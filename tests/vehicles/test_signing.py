"""MAVLink 2 signing on the ground station: key files (K1), verification and replay protection,
a signed link against a signing pymavlink peer, refusal of unsigned / wrongly signed vehicles
(counted, one event per source), provisioning with SETUP_SIGNING, and ``executor keys``."""

from __future__ import annotations

import hashlib
import os
import stat
import struct
import time
from pathlib import Path

import pytest
from fake_vehicle import FakeVehicle, signing_now
from ports import free_block

from executor.cli.main import main as executor_main
from vehicles.driver import VehicleDriver
from vehicles.frames import Geodetic
from vehicles.link import LinkError, MavLink, mavlink
from vehicles.provision import provision
from vehicles.signing import (
    BAD_SIGNATURE,
    REPLAYED,
    SIGNATURE_OK,
    STALE,
    KeyFileError,
    SignatureVerifier,
    SigningConfig,
    fingerprint,
    parse_key_text,
    read_key,
    signing_timestamp,
    write_key,
)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
ORIGIN = Geodetic(47.397742, 8.545594, 488.0)


def _wait(pred, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


# ---- key files ---------------------------------------------------------------------------------

def test_key_file_format_mode_and_fingerprint(tmp_path: Path) -> None:
    path = tmp_path / "uav1.key"
    secret = write_key(path)
    text = path.read_text()
    assert len(text) == 65 and text.endswith("\n") and text[:64] == secret.hex()
    assert text[:64] == text[:64].lower()
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert read_key(path) == secret
    assert fingerprint(secret) == hashlib.sha256(secret).hexdigest()[:16]
    assert len(fingerprint(secret)) == 16
    with pytest.raises(KeyFileError, match="already exists"):
        write_key(path)
    assert read_key(path) == secret  # untouched


def test_key_file_mode_ignores_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        path = tmp_path / "k"
        write_key(path)
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize(("content", "words"), [
    ("abc\n", "64 hex characters"), ("zz" * 32 + "\n", "non-hex"), ("00" * 32, "all-zero"),
    ("", "64 hex"), ("\xff\xfe", "not"),
])
def test_bad_key_files_are_one_line_errors(tmp_path: Path, content: str, words: str) -> None:
    path = tmp_path / "bad.key"
    path.write_bytes(content.encode("latin-1"))
    with pytest.raises(KeyFileError, match=words) as err:
        read_key(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_key_reader_strips_whitespace_and_accepts_uppercase(tmp_path: Path) -> None:
    path = tmp_path / "k"
    path.write_text("  " + KEY.hex().upper() + "\r\n\n")
    assert read_key(path) == KEY
    assert parse_key_text(KEY.hex()) == KEY


def test_key_reader_refuses_what_is_not_a_file(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="no such file"):
        read_key(tmp_path / "missing")
    with pytest.raises(KeyFileError, match="directory"):
        read_key(tmp_path)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(KeyFileError, match="not a regular file"):
        read_key(fifo)  # must not block
    big = tmp_path / "big"
    big.write_text("a" * 10_000)
    with pytest.raises(KeyFileError, match="bytes"):
        read_key(big)


# ---- verification ------------------------------------------------------------------------------

def _signed_frame(key: bytes, timestamp: int, sysid: int = 1, link_id: int = 0) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    return mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav)


def test_verifier_signature_replay_and_stale_streams() -> None:
    v = SignatureVerifier(KEY)
    now = signing_timestamp()
    frame = _signed_frame(KEY, now)
    assert v.check(frame, 1, 1) == SIGNATURE_OK
    assert v.check(frame, 1, 1) == REPLAYED  # the same frame again
    assert v.check(_signed_frame(KEY, now + 5), 1, 1) == SIGNATURE_OK
    tampered = bytearray(_signed_frame(KEY, now + 9))
    tampered[12] ^= 0x01  # a payload bit
    assert v.check(bytes(tampered), 1, 1) == BAD_SIGNATURE
    assert v.check(_signed_frame(OTHER_KEY, now + 10), 1, 1) == BAD_SIGNATURE
    # a new stream (other link id) two minutes old is refused, one 30 s old accepted
    assert v.check(_signed_frame(KEY, now - 12_000_000, link_id=3), 1, 1) == STALE
    assert v.check(_signed_frame(KEY, now - 3_000_000, link_id=4), 1, 1) == SIGNATURE_OK


def test_forged_future_timestamp_does_not_lock_out_the_stream() -> None:
    """Regression: pymavlink's check_signature records a frame's timestamp before checking its
    signature, so one forged frame with a huge timestamp makes every real frame 'old'. The
    verifier checks the signature first."""
    v = SignatureVerifier(KEY)
    now = signing_timestamp()
    assert v.check(_signed_frame(KEY, now), 1, 1) == SIGNATURE_OK
    forged = bytearray(_signed_frame(OTHER_KEY, now + 10**12))  # wrong key, far future
    assert v.check(bytes(forged), 1, 1) == BAD_SIGNATURE
    assert v.check(_signed_frame(KEY, now + 100), 1, 1) == SIGNATURE_OK


# ---- a signed link -----------------------------------------------------------------------------

def test_signed_link_talks_to_a_signing_vehicle() -> None:
    port = free_block(41)
    with FakeVehicle(port, key=KEY, heartbeat_hz=20.0) as fake:
        link = MavLink(f"udpin://127.0.0.1:{port}", signing=SigningConfig(KEY)).open()
        try:
            assert link.wait_heartbeat(5.0)
            assert _wait(lambda: len([m for m in fake.received
                                      if m.get_type() == "HEARTBEAT"]) >= 2)
            h = link.health()
        finally:
            link.close()
    assert h.signing and h.signed_received > 0 and h.unsigned_dropped == 0
    assert h.signing_problem is None
    ours = [m for m in fake.received if m.get_type() == "HEARTBEAT"]
    # pymavlink verified each of our frames with the key (else they would be BAD_DATA)
    assert ours and all(m.get_signed() for m in ours) and fake.rejected == 0
    assert {m._link_id for m in ours} == {SigningConfig(KEY).link_id}


def test_vehicle_with_an_old_signing_clock_catches_up() -> None:
    """A vehicle whose signing timestamp restarted an hour back (PX4 reboots with the stored
    one): its first frames are a stale new stream; our heartbeat, sent to the address they
    came from, moves its clock up (the receiver adopts a newer verified timestamp) and the
    link then pins it."""
    port = free_block(41)
    with FakeVehicle(port, key=KEY, heartbeat_hz=20.0, stale_clock_s=3600.0):
        link = MavLink(f"udpin://127.0.0.1:{port}", signing=SigningConfig(KEY)).open()
        try:
            assert link.wait_heartbeat(5.0)
            kinds = [e.kind for e in link.events()]
        finally:
            link.close()
    assert kinds.count("stale") == 1 and "pinned" in kinds


def test_unsigned_vehicle_is_refused_once_per_source_and_named() -> None:
    port = free_block(41)
    with FakeVehicle(port, heartbeat_hz=50.0, position_hz=20.0):
        events = []
        drv = VehicleDriver("uav1", f"udpin://127.0.0.1:{port}", "px4", ORIGIN,
                            signing=SigningConfig(KEY),
                            on_link_event=lambda vid, ev: events.append((vid, ev)))
        try:
            with pytest.raises(LinkError, match="uav1: answers unsigned") as err:
                drv.connect(1.0)
            h = drv.link.health()
            state = drv.state()
        finally:
            drv.close()
    assert ("executor keys provision" in str(err.value)
            and f"127.0.0.1:{port + 40}" in str(err.value))
    assert h.unsigned_dropped >= 1 and h.received == 0 and not h.connected
    assert state.position_ned is None and state.mode == "UNKNOWN"
    unsigned = [ev for _, ev in events if ev.kind == "unsigned"]
    assert len(unsigned) == 1 and unsigned[0].source == f"127.0.0.1:{port + 40}"
    assert unsigned[0].sysid == 1 and unsigned[0].is_attack


def test_wrongly_signed_vehicle_is_refused() -> None:
    port = free_block(41)
    with FakeVehicle(port, key=OTHER_KEY, heartbeat_hz=50.0):
        link = MavLink(f"udpin://127.0.0.1:{port}", name="uav2",
                       signing=SigningConfig(KEY)).open()
        try:
            assert not link.wait_heartbeat(0.8)
            problem = link.signing_problem()
            events = link.events()
        finally:
            link.close()
    assert problem is not None and "do not verify" in problem and problem.startswith("uav2")
    assert [e.kind for e in events] == ["bad_signature"]


def test_unsigned_and_replayed_frames_at_the_vehicle_address_never_reach_the_state() -> None:
    """Spoofing that fakes the vehicle's own address (simulated by injecting datagrams as if
    they came from it): with signing, unsigned frames and replays of real signed frames are
    dropped; the vehicle's own signed telemetry keeps flowing."""
    port = free_block(41)
    with FakeVehicle(port, key=KEY, heartbeat_hz=20.0, position_hz=20.0,
                     position=(1.0, 2.0, -3.0)):
        drv = VehicleDriver("uav1", f"udpin://127.0.0.1:{port}", "px4", ORIGIN,
                            signing=SigningConfig(KEY))
        captured: list[bytes] = []
        drv.link.add_raw_listener(captured.append)
        try:
            drv.open()
            assert drv.link.wait_heartbeat(5.0)
            assert _wait(lambda: drv.state().position_ned is not None and len(captured) >= 5)
            addr = ("127.0.0.1", port + 40)
            spoof = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            for _ in range(20):
                drv.link._on_bytes(spoof.local_position_ned_encode(
                    0, 50.0, 50.0, -50.0, 0, 0, 0).pack(spoof), addr)
                drv.link._on_bytes(spoof.heartbeat_encode(
                    2, 12, 129, 0, 4).pack(spoof), addr)  # "armed"
            for frame in captured[:5]:
                drv.link._on_bytes(frame, addr)  # replays
            time.sleep(0.2)
            s = drv.state()
            h = drv.link.health()
        finally:
            drv.close()
    assert s.position_ned is not None and abs(s.position_ned[0] - 1.0) < 1e-6
    assert not s.armed
    assert h.unsigned_dropped == 40 and h.replay_dropped >= 5
    kinds = [e.kind for e in drv.link.events()]
    assert kinds.count("unsigned") == 1 and kinds.count("replay") == 1


def test_signed_vehicle_may_move_to_a_new_address_after_silence() -> None:
    """With signing the pin follows a *verified* heartbeat from a new address once the old
    one fell silent (a vehicle that rebooted onto another port); without a key it never does."""
    port = free_block(78)
    link = MavLink(f"udpin://127.0.0.1:{port}", signing=SigningConfig(KEY),
                   repin_after=0.5).open()
    try:
        with FakeVehicle(port, key=KEY, heartbeat_hz=20.0):
            assert link.wait_heartbeat(5.0)
        assert link.pinned_address == f"127.0.0.1:{port + 40}"
        time.sleep(0.8)
        with FakeVehicle(port, key=KEY, heartbeat_hz=20.0, bind_port=port + 77):
            assert _wait(lambda: link.pinned_address == f"127.0.0.1:{port + 77}")
    finally:
        link.close()
    assert "repinned" in [e.kind for e in link.events()]


# ---- provisioning ------------------------------------------------------------------------------

def test_provision_a_vehicle_then_it_signs() -> None:
    port = free_block(41)
    with FakeVehicle(port, heartbeat_hz=20.0) as fake:
        result = provision(f"udpin://127.0.0.1:{port}", KEY, timeout=5.0)
        assert result.ok and result.sysid == 1 and not result.already, result.message
        assert fake.key == KEY and len(fake.setup_signing_seen) >= 1
        ts = fake.setup_signing_seen[0].initial_timestamp
        assert abs(ts - signing_now()) < 60 * 100_000  # "now", in 10 µs since 2015
        again = provision(f"udpin://127.0.0.1:{port}", KEY, timeout=5.0)
    assert again.ok and again.already


def test_provision_refuses_armed_and_other_keyed_vehicles() -> None:
    port = free_block(42)
    with FakeVehicle(port, heartbeat_hz=20.0, base_mode=1 | 128) as fake:
        armed = provision(f"udpin://127.0.0.1:{port}", KEY, timeout=3.0)
        assert not armed.ok and "armed" in armed.message and fake.key is None
    with FakeVehicle(port + 1, heartbeat_hz=20.0, key=OTHER_KEY) as fake:
        other = provision(f"udpin://127.0.0.1:{port + 1}", KEY, timeout=3.0)
        assert not other.ok and "another key" in other.message and fake.key == OTHER_KEY


def test_provision_reports_a_vehicle_that_ignores_setup_signing() -> None:
    port = free_block(41)
    with FakeVehicle(port, heartbeat_hz=20.0, accept_setup_signing=False):
        result = provision(f"udpin://127.0.0.1:{port}", KEY, timeout=1.5, attempts=2)
    assert not result.ok and "still sends unsigned" in result.message


# ---- executor keys -----------------------------------------------------------------------------

def test_keys_new_and_fingerprint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "fleet.key"
    assert executor_main(["keys", "new", str(path)]) == 0
    out = capsys.readouterr().out
    secret = read_key(path)
    assert fingerprint(secret) in out and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert executor_main(["keys", "new", str(path)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and len(err.strip().splitlines()) == 1
    assert read_key(path) == secret
    assert executor_main(["keys", "new", str(tmp_path / "no" / "dir.key")]) == 2
    assert executor_main(["keys", "fingerprint", str(path)]) == 0
    assert capsys.readouterr().out.strip() == fingerprint(secret)


def test_keys_provision_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = tmp_path / "k"
    write_key(key, KEY)
    port = free_block(42)
    with FakeVehicle(port, heartbeat_hz=20.0) as fake:
        code = executor_main(["keys", "provision", "--connect", f"udpin://127.0.0.1:{port}",
                              "--key", str(key), "--timeout", "5"])
        assert code == 0 and fake.key == KEY
    assert "now signs" in capsys.readouterr().out
    with FakeVehicle(port + 1, heartbeat_hz=20.0, accept_setup_signing=False):
        code = executor_main(["keys", "provision", "--connect",
                              f"udpin://127.0.0.1:{port + 1}", "--key", str(key),
                              "--timeout", "1.5"])
    assert code == 1
    capsys.readouterr()
    bad = tmp_path / "bad"
    bad.write_text("nope")
    for argv in (["--connect", "udpin://[::1:1", "--key", str(key)],
                 ["--connect", "udpin://127.0.0.1:1", "--key", str(bad)],
                 ["--connect", "udpout://256.0.0.1:14550", "--key", str(key)]):
        assert executor_main(["keys", "provision", *argv]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_signing_timestamp_epoch() -> None:
    assert signing_timestamp(1420070400.0) == 0
    assert signing_timestamp(1420070401.0) == 100_000
    # the 6-byte field holds it for centuries
    assert signing_timestamp() < 2**48 and struct.pack("<Q", signing_timestamp())[6:] == b"\0\0"


def test_keys_bus_writes_the_bus_credentials(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """``executor keys bus DIR`` writes contract K4's CA and certificates (executor.bus.auth),
    with --host as an extra SAN, and never overwrites."""
    from cryptography import x509

    target = tmp_path / "creds"
    assert executor_main(["keys", "bus", str(target), "--station", "gs1", "--client", "w",
                          "--days", "30", "--host", "10.1.2.3"]) == 0
    out = capsys.readouterr().out
    assert str(target / "ca.pem") in out and str(target / "gs1.pem") in out
    cert = x509.load_pem_x509_certificate((target / "gs1.pem").read_bytes())
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "10.1.2.3" in {str(ip) for ip in sans.get_values_for_type(x509.IPAddress)}
    assert (target / "w.key").stat().st_mode & 0o077 == 0
    assert executor_main(["keys", "bus", str(target)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert executor_main(["keys", "bus", str(tmp_path / "no" / "such")]) == 2
