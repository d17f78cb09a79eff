"""Commands whose ack is lost are confirmed by the vehicle's own state (heartbeat mode and armed
flag, landed state), as QGroundControl validates mode changes against the heartbeat; a link
without the key of a signing vehicle is named instead of timing out in silence."""

from __future__ import annotations

import pytest
from fake_vehicle import FakeVehicle, Reply
from ports import free_block

from vehicles.autopilots import CommandError
from vehicles.autopilots.base import STATE_CONFIRMED_RETRIES
from vehicles.autopilots.px4 import encode_custom_mode
from vehicles.driver import VehicleDriver
from vehicles.frames import Geodetic
from vehicles.link import mavlink

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
LAND = encode_custom_mode(4, 6)


def _driver(port: int, autopilot: str = "px4", name: str = "uav1") -> VehicleDriver:
    drv = VehicleDriver(name, f"udpin://127.0.0.1:{port}", autopilot, ORIGIN)
    drv.connect(5.0)
    return drv


def test_lost_mode_ack_is_confirmed_by_the_heartbeat() -> None:
    port = free_block(41)
    fake = FakeVehicle(port, replies={mavlink.MAV_CMD_DO_SET_MODE: Reply([None])})

    def on(msg) -> None:  # the vehicle switches, its ack is lost
        if msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            fake.custom_mode = int(msg.param2) << 16 | int(msg.param3) << 24

    fake.on_message = on
    with fake:
        drv = _driver(port)
        try:
            res = drv.land()
            assert drv.state().mode == "AUTO.LAND"
        finally:
            drv.close()
    assert res.accepted and res.confirmed_by == "state" and res.attempts == 1
    assert "confirmed by the vehicle's state" in res.describe()


def test_lost_arm_ack_is_confirmed_by_the_armed_flag() -> None:
    port = free_block(41)
    fake = FakeVehicle(port, replies={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: Reply([None])})

    def on(msg) -> None:
        if msg.get_type() == "COMMAND_LONG" and \
                msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            fake.armed = msg.param1 == 1

    fake.on_message = on
    with fake:
        drv = _driver(port)
        try:
            armed = drv.arm()
            disarmed = drv.disarm()
        finally:
            drv.close()
    assert armed.accepted and armed.confirmed_by == "state"
    assert disarmed.accepted and disarmed.confirmed_by == "state"


def test_a_command_with_no_effect_and_no_ack_fails_after_every_send() -> None:
    port = free_block(41)
    with FakeVehicle(port, replies={mavlink.MAV_CMD_DO_SET_MODE: Reply([None])}) as fake:
        drv = _driver(port)
        try:
            with pytest.raises(CommandError) as err:
                drv.set_mode("AUTO.LAND")
        finally:
            drv.close()
    sent = [m for _, m in fake.commands if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    n = STATE_CONFIRMED_RETRIES
    assert [m.confirmation for m in sent] == list(range(n))
    assert f"no COMMAND_ACK after {n} attempts" in str(err.value)


def test_a_resent_takeoff_refused_after_the_first_worked_is_accepted() -> None:
    """ArduPilot refuses NAV_TAKEOFF once it is climbing: the first ack lost, the re-sent one
    FAILED, the landed state TAKEOFF says the first one worked."""
    port = free_block(41)
    fake = FakeVehicle(port, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                       replies={mavlink.MAV_CMD_NAV_TAKEOFF: Reply(
                           [None, mavlink.MAV_RESULT_FAILED], text="Takeoff failed")})

    sends = []

    def on(msg) -> None:  # the first ack and landed state are lost; the re-send is refused
        if msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            sends.append(msg)
            if len(sends) == 2:
                fake.send(fake.mav.extended_sys_state_encode(0,
                                                             mavlink.MAV_LANDED_STATE_TAKEOFF))

    fake.on_message = on
    with fake:
        drv = _driver(port, "ardupilot")
        try:
            drv.takeoff(3.0)  # no CommandError
        finally:
            drv.close()
    sent = [m for _, m in fake.commands if m.command == mavlink.MAV_CMD_NAV_TAKEOFF]
    assert len(sent) == 2


def test_an_unkeyed_link_to_a_signing_vehicle_is_named() -> None:
    port = free_block(41)
    with FakeVehicle(port, key=bytes(range(1, 33))):
        drv = _driver(port, name="uav7")
        try:
            problem = drv.signing_problem()
            assert problem is not None and problem.startswith("uav7: the vehicle signs")
            assert drv.state().link.signing_problem == problem
            with pytest.raises(CommandError) as err:
                drv.arm()
        finally:
            drv.close()
    assert "no COMMAND_ACK" in str(err.value) and "signing key" in str(err.value)
