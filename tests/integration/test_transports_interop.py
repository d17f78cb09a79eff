"""The other vehicle URLs against the mock: ``tcp://`` (a TCP server, as ArduPilot SITL's 5760)
and ``udpout://`` (the mock binds, the ground station talks first), signed too."""

from __future__ import annotations

import socket

import pytest
from interop import connect, fleet, home_of, wait_for, write_key
from ports import free_port

from sitl_mock.launcher import VehicleSpec


@pytest.mark.parametrize("scheme, autopilot", [("tcp", "ardupilot"), ("udpout", "px4")])
def test_tcp_and_udpout_vehicles_connect_configure_and_obey_signed(scheme, autopilot, tmp_path):
    key = write_key(tmp_path / "k.key")
    kw = {"tcp_port": free_port(socket.SOCK_STREAM)} if scheme == "tcp" else \
        {"gcs_port": 0, "local_port": free_port()}
    spec = VehicleSpec(0, 7, home_of(0), autopilot=autopilot, signing_key=tmp_path / "k.key",
                       **kw)
    with fleet([spec]) as f:
        url = f.urls[0]
        assert url.startswith(f"{scheme}://")
        drv = connect(url, autopilot, signing=key)
        try:
            assert drv.link.target_system == 7 and drv.signed
            assert drv.read_limits().offboard_timeout > 0
            hold = drv.autopilot.hold_mode if autopilot == "px4" else "GUIDED"
            drv.set_mode(hold)
            drv.arm()
            wait_for(lambda: drv.state().armed, "armed")
            drv.disarm()
            wait_for(lambda: not drv.state().armed, "disarmed")
            h = drv.state().link
        finally:
            drv.close()
    assert h.unsigned_dropped == 0 and h.bad_signature_dropped == 0 and h.signed_received > 20
