"""The conformance bench's own plumbing, against the mock (no real SITL needed): the ArduCopter
command line, and "ready" as the autopilot says it on a link that streams nothing unasked."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest
from ports import free_port

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import conformance  # noqa: E402

from sitl_mock.launcher import MockFleet, VehicleSpec, default_home  # noqa: E402


def _instance(url: str, tmp: Path, index: int = 2, sysid: int = 3) -> conformance.Instance:
    return conformance.Instance("uav1", "ardupilot", index, sysid, url, url, tmp)


def test_arducopter_starts_without_waiting_for_a_client_with_its_system_id(tmp_path):
    """ArduPilot SITL's SERIAL0 is tcp:0:wait (no boot until a client connects): the bench
    gives ``--serial0 tcp:0``; ``--sysid`` sets MAV_SYSID; no stale ``-S``."""
    cmd = conformance.ardupilot_command(Path("/x/arducopter"), _instance("tcp://h:5780", tmp_path),
                                        (50.1, 14.4, 250.0), "a.parm,b.parm")
    assert cmd[0] == "/x/arducopter" and "-S" not in cmd
    assert cmd[cmd.index("--serial0") + 1] == "tcp:0"
    assert cmd[cmd.index("--sysid") + 1] == "3" and cmd[cmd.index("-I") + 1] == "2"
    assert cmd[cmd.index("--home") + 1] == "50.10000000,14.40000000,250.00,0"
    assert cmd[cmd.index("--defaults") + 1] == "a.parm,b.parm"


def test_wait_ready_asks_for_what_an_arducopter_link_does_not_stream(tmp_path):
    """The mock's ArduPilot flavour, like ArduCopter on SERIAL1, streams only HEARTBEAT until
    asked: wait_ready asks for GPS_RAW_INT, HOME_POSITION and SYS_STATUS itself and returns
    once the pre-arm bit is set (it timed out waiting for a streamed GPS_RAW_INT before)."""
    port = free_port(socket.SOCK_STREAM)
    spec = VehicleSpec(instance=0, sysid=1, home=default_home(0), autopilot="ardupilot",
                       tcp_port=port)
    with MockFleet([spec], speedup=2.0):
        inst = _instance(f"tcp://127.0.0.1:{port}", tmp_path, index=0, sysid=1)
        try:
            conformance.wait_ready(inst, timeout=60.0)
            conn = conformance.side_link(inst)
            conn.mav.command_long_send(1, 1, conformance.mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE,
                                       0, conformance.mavutil.mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                                       0, 0, 0, 0, 0, 0)
            m = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=5.0)
            assert m is not None and m.onboard_control_sensors_health & conformance.PREARM_CHECK
            end = conformance.end_state(inst)
            assert end.safe and end.short() == "disarmed/on_ground"
        finally:
            conformance.close_link(inst)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
