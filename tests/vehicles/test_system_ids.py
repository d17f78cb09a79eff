"""System ids: ArduPilot master's ``MAV_SYSID`` where it exists, ``SYSID_THISMAV`` where not
(older ArduPilot), PX4's ``MAV_SYS_ID``; read and set through the parameter protocol."""

from __future__ import annotations

import socket

import pytest
from fake_vehicle import FakeVehicle, Param, ardupilot_dialect
from pymavlink.dialects.v20 import common as mavlink

from vehicles.driver import VehicleDriver
from vehicles.frames import Geodetic
from vehicles.params import ParamError

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
I16 = mavlink.MAV_PARAM_TYPE_INT16
I32 = mavlink.MAV_PARAM_TYPE_INT32


def _port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _ardupilot(params: dict[str, Param]) -> tuple[FakeVehicle, str]:
    gcs = _port()
    fake = FakeVehicle(gcs, bind_port=_port(), params=params, encoding="c_cast",
                       autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                       dialect=ardupilot_dialect(), heartbeat_hz=20.0)
    return fake, f"udpin://127.0.0.1:{gcs}"


def _driver(url: str, autopilot: str) -> VehicleDriver:
    drv = VehicleDriver("uav1", url, autopilot, ORIGIN)
    drv.connect(5.0)
    return drv


@pytest.mark.parametrize("name", ["MAV_SYSID", "SYSID_THISMAV"])
def test_ardupilot_system_id_in_the_parameter_it_has(name: str) -> None:
    """Master answers MAV_SYSID (and ignores SYSID_THISMAV); an older ArduPilot the reverse:
    the id is read from, and set in, the one the vehicle has."""
    fake, url = _ardupilot({name: Param(I16, 1, 1, 255)})
    with fake:
        drv = _driver(url, "ardupilot")
        try:
            assert drv.read_system_id(timeout=0.3) == (name, 1)
            assert drv.set_system_id(7, timeout=0.3) == name
            assert fake.params[name].value == 7
            assert drv.read_system_id(timeout=0.3) == (name, 7)
            with pytest.raises(ValueError, match="outside ardupilot's 1..255"):
                drv.set_system_id(0)
        finally:
            drv.close()
    assert set(fake.params) == {name}  # the other name was never created


def test_master_name_wins_when_both_answer() -> None:
    fake, url = _ardupilot({"MAV_SYSID": Param(I16, 3, 1, 255),
                            "SYSID_THISMAV": Param(I16, 1, 1, 255)})
    with fake:
        drv = _driver(url, "ardupilot")
        try:
            assert drv.read_system_id(timeout=0.3) == ("MAV_SYSID", 3)
        finally:
            drv.close()


def test_px4_system_id_and_a_vehicle_without_one() -> None:
    gcs = _port()
    with FakeVehicle(gcs, bind_port=_port(), params={"MAV_SYS_ID": Param(I32, 1, 1, 250)},
                     heartbeat_hz=20.0) as fake:
        drv = _driver(f"udpin://127.0.0.1:{gcs}", "px4")
        try:
            assert drv.read_system_id(timeout=0.3) == ("MAV_SYS_ID", 1)
            assert drv.set_system_id(4, timeout=0.3) == "MAV_SYS_ID"
            assert fake.params["MAV_SYS_ID"].value == 4
            with pytest.raises(ValueError, match="outside px4's 1..250"):
                drv.set_system_id(251)
        finally:
            drv.close()
    fake, url = _ardupilot({})
    with fake:
        drv = _driver(url, "ardupilot")
        try:
            with pytest.raises(ParamError, match="MAV_SYSID or SYSID_THISMAV"):
                drv.read_system_id(timeout=0.2, retries=2)
        finally:
            drv.close()
