"""MAVLink 2 signing on the vehicle (issue 11 §1, key file K1): only correctly signed packets
are obeyed (unsigned RADIO_STATUS excepted), replays are refused, everything sent is signed,
the key survives a restart, SETUP_SIGNING works as on ArduPilot; and the outside check with
``executor sitl --signing-key``."""

from __future__ import annotations

import hashlib
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ports import free_block
from sitl_gcs import PX4_BANK, InProcessSim, M

from sitl_mock.signing import SigningError, fingerprint, now_timestamp, read_key_file

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def write_key(path: Path, key: bytes = KEY) -> Path:
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    return path


def signer(key: bytes, sysid: int = 255, link_id: int = 0) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = now_timestamp()
    mav.signing.sign_outgoing = True
    return mav


def arm_frame(mav: M.MAVLink, force: bool = True) -> bytes:
    return mav.command_long_encode(1, 1, ARM, 0, 1, 21196 if force else 0, 0, 0, 0, 0,
                                   0).pack(mav)


def signed_sim(tmp_path: Path, autopilot: str = "px4", key: bytes = KEY, **cfg):
    return InProcessSim(autopilot, heartbeat=False, signing_key=key,
                        state_file=tmp_path / "state.json", **cfg)


def test_unsigned_and_wrongly_signed_commands_are_refused_signed_ones_obeyed(tmp_path):
    sim = signed_sim(tmp_path)
    sim.run(1.5)
    plain = M.MAVLink(None, srcSystem=200, srcComponent=190)
    sim.send_raw(arm_frame(plain))  # unsigned, with the force magic 21196
    sim.send_raw(arm_frame(signer(OTHER_KEY, 200)))  # signed with another key
    assert not sim.ap.armed and "COMMAND_ACK" not in sim.history
    c = sim.ap.signing.counters
    assert c.refused_unsigned == 1 and c.refused_bad_signature == 1
    good = signer(KEY)
    frame = arm_frame(good, force=False)
    sim.send_raw(frame)
    assert sim.ap.armed and sim.latest["COMMAND_ACK"].result == M.MAV_RESULT_ACCEPTED
    # the same frame again is a replay
    sim.ap.armed = False
    sim.send_raw(frame)
    assert not sim.ap.armed and sim.ap.signing.counters.refused_replay == 1
    assert sim.ap.refused["unsigned"] == 1


def test_a_new_stream_more_than_a_minute_old_is_refused(tmp_path):
    sim = signed_sim(tmp_path)
    sim.run(1.5)
    old = signer(KEY, sysid=201)
    old.signing.timestamp = now_timestamp() - 2 * 60 * 100_000  # two minutes ago
    sim.send_raw(arm_frame(old))
    assert not sim.ap.armed and sim.ap.signing.counters.refused_old_stream == 1


def test_unsigned_radio_status_is_the_only_exception(tmp_path):
    sim = signed_sim(tmp_path, "ardupilot")
    sim.run(1.0)
    plain = M.MAVLink(None, srcSystem=51, srcComponent=68)
    sim.send_raw(plain.radio_status_encode(200, 190, 50, 40, 30, 0, 0).pack(plain))
    sim.send_raw(plain.heartbeat_encode(M.MAV_TYPE_GCS, 0, 0, 0, 0).pack(plain))
    c = sim.ap.signing.counters
    assert c.accepted_unsigned_exception == 1 and c.refused_unsigned == 1
    assert sim.ap.gcs_last_heartbeat is None  # the unsigned heartbeat was not taken


def test_everything_sent_is_signed_with_the_key(tmp_path):
    sim = signed_sim(tmp_path)
    frames: list[bytes] = []
    inner = sim.ap.transmit
    sim.ap.transmit = lambda buf: (frames.append(bytes(buf)), inner(buf))
    sim.run(2.0)
    assert len(frames) > 20
    for f in frames:
        assert f[0] == 0xFD and f[2] & 0x01, "unsigned frame sent"
        assert hashlib.sha256(KEY + f[:-6]).digest()[:6] == f[-6:]
    stamps = [struct.unpack("<IH", f[-12:-6]) for f in frames]
    ts = [lo | (hi << 32) for lo, hi in stamps]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)
    assert abs(ts[0] - now_timestamp()) < 10 * 100_000  # GPS/RTC time since 2015


def test_the_key_survives_a_restart(tmp_path):
    state = tmp_path / "state.json"
    first = InProcessSim(heartbeat=False, signing_key=KEY, state_file=state)
    first.run(0.5)
    first.ap.close()
    assert oct(state.stat().st_mode & 0o777) == "0o600"
    # restarted without --signing-key: the stored key is still in force
    again = InProcessSim(heartbeat=False, state_file=state)
    assert again.ap.signing.active and again.ap.signing.secret == KEY
    again.run(1.5)
    plain = M.MAVLink(None, srcSystem=200, srcComponent=190)
    again.send_raw(arm_frame(plain))
    assert not again.ap.armed
    # the timestamp restarts a minute past the stored one (ArduPilot load_signing_key)
    stored = __import__("json").loads(state.read_text())["timestamp"]
    assert again.ap.signing.timestamp >= stored + 60 * 100_000 or \
        again.ap.signing.timestamp >= now_timestamp() - 100_000


def test_setup_signing_as_on_ardupilot(tmp_path):
    state = tmp_path / "state.json"
    sim = InProcessSim("ardupilot", heartbeat=False, state_file=state)
    sim.run(1.0)
    assert not sim.ap.signing.active
    plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
    # no key yet: an unsigned SETUP_SIGNING is taken (that is how a vehicle is provisioned)
    sim.send_raw(plain.setup_signing_encode(1, 1, list(KEY), now_timestamp()).pack(plain))
    assert sim.ap.signing.active and sim.ap.signing.secret == KEY
    # once signed, an unsigned SETUP_SIGNING (e.g. an attacker disabling it) is refused
    sim.send_raw(plain.setup_signing_encode(1, 1, [0] * 32, 0).pack(plain))
    assert sim.ap.signing.active
    # signed with the key: rotate, then disable with an all-zero key and timestamp 0
    good = signer(KEY)
    sim.send_raw(good.setup_signing_encode(1, 1, list(OTHER_KEY), now_timestamp()).pack(good))
    assert sim.ap.signing.secret == OTHER_KEY
    good2 = signer(OTHER_KEY)
    sim.send_raw(good2.setup_signing_encode(1, 1, [0] * 32, 0).pack(good2))
    assert not sim.ap.signing.active
    sim.send_raw(arm_frame(plain, force=False))
    assert "COMMAND_ACK" in sim.history  # unsigned packets are taken again


def test_px4_refuses_setup_signing_while_armed(tmp_path):
    sim = InProcessSim(heartbeat=False, state_file=tmp_path / "s.json")
    sim.run(1.5)
    assert sim.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
    sim.send_raw(plain.setup_signing_encode(1, 1, list(KEY), now_timestamp()).pack(plain))
    assert not sim.ap.signing.active


def test_key_file_format_k1(tmp_path):
    good = write_key(tmp_path / "k.key")
    assert read_key_file(good) == KEY
    assert fingerprint(KEY) == hashlib.sha256(KEY).hexdigest()[:16]
    for text in ("abc\n", KEY.hex()[:-1] + "g\n", KEY.hex() + "00\n", ""):
        bad = tmp_path / "bad.key"
        bad.write_text(text)
        with pytest.raises(SigningError, match=str(bad)):
            read_key_file(bad)
    with pytest.raises(SigningError, match="not a regular file"):
        read_key_file(tmp_path)


def _recv_until(sock: socket.socket, parser, pred, seconds: float):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            data, addr = sock.recvfrom(65536)
        except TimeoutError:
            continue
        for m in parser.parse_buffer(data) or []:
            if pred(m):
                return m, addr
    return None, None


def test_executor_sitl_with_a_signing_key_refuses_unsigned_arming(tmp_path):
    """The outside check of issue 11: ``executor sitl --count N --signing-key FILE``; an
    unsigned COMPONENT_ARM_DISARM (even with force 21196) is not accepted and the vehicle
    stays disarmed; the same command signed with the key arms it."""
    key = write_key(tmp_path / "fleet.key")
    base = free_block(2, PX4_BANK)
    proc = subprocess.Popen(
        [sys.executable, "-m", "executor", "sitl", "--count", "2", "--base-port", str(base),
         "--signing-key", str(key), "--ready-delay", "0.5", "--state-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline() for _ in range(3)]
        assert "signed" in lines[0] and "2 vehicle(s) up" in lines[2], lines
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", base))
        gcs.settimeout(0.2)
        verify = M.MAVLink(None)
        verify.signing.secret_key = KEY  # the ground station checks what it hears
        hb, vehicle = _recv_until(gcs, verify, lambda m: m.get_type() == "HEARTBEAT", 10)
        assert hb is not None and hb.get_srcSystem() == 1
        assert verify.signing.goodsig_count > 0 and verify.signing.badsig_count == 0
        time.sleep(0.8)  # the estimate becomes valid (ready delay 0.5 s)
        plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
        gcs.sendto(arm_frame(plain), vehicle)
        ack, _ = _recv_until(gcs, verify, lambda m: m.get_type() == "COMMAND_ACK", 1.5)
        assert ack is None
        hb, _ = _recv_until(gcs, verify, lambda m: m.get_type() == "HEARTBEAT", 3)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        good = signer(KEY)
        gcs.sendto(arm_frame(good, force=False), vehicle)
        ack, _ = _recv_until(gcs, verify, lambda m: m.get_type() == "COMMAND_ACK", 3)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        hb, _ = _recv_until(gcs, verify, lambda m: m.get_type() == "HEARTBEAT"
                            and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 3)
        assert hb is not None
        gcs.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
        err = proc.stderr.read()
        proc.stdout.close()
        proc.stderr.close()
    assert "Traceback" not in err
    assert any(p.name.endswith(".json") for p in tmp_path.iterdir())  # keys kept in state


def test_executor_sitl_bad_key_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    r = subprocess.run([sys.executable, "-m", "executor", "sitl", "--count", "2",
                        "--signing-key", str(bad)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert str(bad) in r.stderr and r.stdout == ""
    assert os.path.exists(bad)
