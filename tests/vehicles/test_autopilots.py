"""Autopilot flavours: mode encoding, the command protocol (ack, retry, refusal in words),
offboard entry only after the stream has run."""

from __future__ import annotations

import time

import pytest
from fake_vehicle import FakeVehicle, Reply
from ports import free_block

from vehicles.autopilots import PX4, ArduPilot, Commander, CommandError, autopilot_for
from vehicles.autopilots.px4 import decode_custom_mode, encode_custom_mode
from vehicles.link import MavLink, mavlink

CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_px4_modes() -> None:
    px4 = PX4()
    assert encode_custom_mode(6) == 6 << 16
    assert decode_custom_mode(encode_custom_mode(4, 3)) == (4, 3)
    assert px4.decode_mode(CUSTOM, encode_custom_mode(6)) == ("OFFBOARD", True)
    assert px4.decode_mode(CUSTOM, encode_custom_mode(4, 3)) == ("AUTO.LOITER", False)
    assert px4.decode_mode(CUSTOM, encode_custom_mode(4, 6)) == ("AUTO.LAND", False)
    assert px4.mode_params("OFFBOARD") == (1.0, 6.0, 0.0)
    assert px4.mode_params(px4.hold_mode) == (1.0, 4.0, 3.0)
    assert px4.decode_mode(0, 0) == ("UNKNOWN", False)
    assert px4.mode_hint("Mode: HOLD") == "AUTO.LOITER"
    assert px4.mode_hint("Failsafe: offboard signal lost - HOLD") == "FAILSAFE"
    assert px4.mode_hint("Armed by external command") is None


def test_ardupilot_modes() -> None:
    ap = autopilot_for("ardupilot")
    assert isinstance(ap, ArduPilot)
    assert ap.decode_mode(CUSTOM, 4) == ("GUIDED", True)
    assert ap.decode_mode(CUSTOM, 17) == ("BRAKE", False)
    assert ap.mode_params("GUIDED") == (1.0, 4.0)
    assert ap.mode_params("LAND") == (1.0, 9.0)
    with pytest.raises(KeyError):
        ap.mode_params("OFFBOARD")


def _commander(port: int) -> tuple[MavLink, Commander]:
    link = MavLink(f"udpin://127.0.0.1:{port}").open()
    assert link.wait_heartbeat(5.0)
    return link, Commander(link, "uav1")


def test_command_accepted() -> None:
    port = free_block(41)
    with FakeVehicle(port) as fake:
        link, cmd = _commander(port)
        try:
            res = PX4().arm(cmd)
        finally:
            link.close()
    assert res.accepted and res.attempts == 1
    sent = [m for _, m in fake.commands]
    assert sent[0].command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and sent[0].param1 == 1


def test_refusal_is_reported_in_words() -> None:
    port = free_block(41)
    replies = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: Reply(
        [mavlink.MAV_RESULT_DENIED], text="Arming denied: Battery too low")}
    with FakeVehicle(port, replies=replies):
        link, cmd = _commander(port)
        try:
            with pytest.raises(CommandError) as err:
                PX4().arm(cmd)
        finally:
            link.close()
    text = str(err.value)
    assert "uav1" in text and "arming refused" in text
    assert "MAV_RESULT_DENIED" in text and "Battery too low" in text


def test_no_ack_retries_with_increasing_confirmation() -> None:
    port = free_block(41)
    replies = {mavlink.MAV_CMD_NAV_LAND: Reply([None, None, mavlink.MAV_RESULT_ACCEPTED])}
    with FakeVehicle(port, replies=replies) as fake:
        link, cmd = _commander(port)
        try:
            res = cmd.command_long(mavlink.MAV_CMD_NAV_LAND, timeout=0.2, retries=3)
        finally:
            link.close()
    assert res.accepted and res.attempts == 3
    assert [m.confirmation for _, m in fake.commands] == [0, 1, 2]


def test_no_ack_at_all() -> None:
    port = free_block(41)
    replies = {mavlink.MAV_CMD_NAV_LAND: Reply([None])}
    with FakeVehicle(port, replies=replies):
        link, cmd = _commander(port)
        try:
            with pytest.raises(CommandError, match="no COMMAND_ACK after 2 attempts"):
                cmd.require(mavlink.MAV_CMD_NAV_LAND, timeout=0.1, retries=2)
        finally:
            link.close()


def test_in_progress_then_accepted() -> None:
    port = free_block(41)
    replies = {mavlink.MAV_CMD_NAV_TAKEOFF: Reply([mavlink.MAV_RESULT_IN_PROGRESS])}
    with FakeVehicle(port, replies=replies) as fake:
        link, cmd = _commander(port)
        try:
            res = cmd.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, timeout=0.5)
        finally:
            link.close()
    assert res.accepted and len(fake.commands) == 1


def test_px4_offboard_entry_waits_for_the_stream() -> None:
    """DO_SET_MODE(OFFBOARD) goes out only once setpoints have streamed for >= 1 s."""
    port = free_block(41)
    with FakeVehicle(port) as fake:
        link, cmd = _commander(port)
        try:
            t0 = time.monotonic()
            PX4().enter_offboard(cmd, lambda: time.monotonic() - t0, time.sleep)
        finally:
            link.close()
    (t_cmd, msg), = fake.commands
    assert msg.command == mavlink.MAV_CMD_DO_SET_MODE and (msg.param2, msg.param3) == (6, 0)
    assert t_cmd - t0 >= 1.0


def test_ardupilot_enters_guided_at_once() -> None:
    port = free_block(41)
    with FakeVehicle(port) as fake:
        link, cmd = _commander(port)
        slept: list[float] = []  # ArduPilot needs no setpoint stream first: no wait at all
        try:
            ArduPilot().enter_offboard(cmd, lambda: 0.0, slept.append)
        finally:
            link.close()
    (_t_cmd, msg), = fake.commands
    assert (msg.param1, msg.param2) == (CUSTOM, 4) and slept == []


def test_temporarily_rejected_mode_is_retried() -> None:
    port = free_block(41)
    replies = {mavlink.MAV_CMD_DO_SET_MODE: Reply(
        [mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_ACCEPTED])}
    with FakeVehicle(port, replies=replies) as fake:
        link, cmd = _commander(port)
        try:
            PX4().hold(cmd)
        finally:
            link.close()
    assert len(fake.commands) == 2
