"""The ground-station-loss failsafe of the ArduPilot flavour as ArduCopter's
``Copter::failsafe_gcs_on_event`` (FS_GCS_ENABLE after FS_GCS_TIMEOUT, the FS_OPTIONS
exceptions, recovery), and PX4's offboard-loss fallback 2 = Stabilized."""

from __future__ import annotations

import pytest
from sitl_gcs import InProcessSim, M

ACCEPTED = M.MAV_RESULT_ACCEPTED


def _guided_hover(sim: InProcessSim, alt: float = 5.0) -> None:
    sim.run(1.2)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == ACCEPTED  # GUIDED
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == ACCEPTED
    assert sim.run(20, lambda: not sim.ap.guided_takeoff)


def test_ardupilot_gcs_failsafe_is_off_by_default_and_options_default_to_16():
    sim = InProcessSim("ardupilot")
    assert sim.ap.p("FS_GCS_ENABLE") == 0 and sim.ap.p("FS_OPTIONS") == 16
    _guided_hover(sim)
    sim.heartbeat = False
    sim.run(15)
    assert sim.mode() == "GUIDED" and sim.ap.armed  # hovers until its battery runs out


@pytest.mark.parametrize("enable, mode", [(1, "RTL"), (5, "LAND"), (7, "BRAKE"), (4, "LAND")])
def test_ardupilot_gcs_failsafe_action_after_fs_gcs_timeout(enable, mode):
    sim = InProcessSim("ardupilot", params={"FS_GCS_ENABLE": enable, "FS_GCS_TIMEOUT": 4.0})
    _guided_hover(sim)
    sim.heartbeat = False
    t_last = sim.ap.gcs_last_heartbeat
    assert sim.run(10, lambda: sim.mode() != "GUIDED")
    assert sim.mode() == mode and sim.ap.failsafe == "no connection to ground station"
    assert sim.t - t_last == pytest.approx(4.0, abs=0.05)
    assert "GCS Failsafe" in sim.statustexts
    # the ground station comes back: the failsafe clears (the mode stays)
    sim.heartbeat = True
    sim.run(1.5)
    assert "GCS Failsafe Cleared" in sim.statustexts and sim.mode() == mode


def test_ardupilot_gcs_failsafe_exceptions_from_fs_options():
    # default FS_OPTIONS 16: a "pilot controlled" mode (BRAKE, the executor's hold) continues
    sim = InProcessSim("ardupilot", params={"FS_GCS_ENABLE": 1})
    _guided_hover(sim)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 17) == ACCEPTED  # BRAKE
    sim.heartbeat = False
    sim.run(8)
    assert sim.mode() == "BRAKE" and "GCS Failsafe - Continuing Pilot Control" in sim.statustexts
    # bit 3 (8) without bit 4: a landing continues, BRAKE does not
    sim = InProcessSim("ardupilot", params={"FS_GCS_ENABLE": 1, "FS_OPTIONS": 8})
    _guided_hover(sim)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 9) == ACCEPTED  # LAND
    sim.heartbeat = False
    sim.run(7)
    assert sim.mode() == "LAND" and "GCS Failsafe - Continuing Landing" in sim.statustexts
    sim = InProcessSim("ardupilot", params={"FS_GCS_ENABLE": 1, "FS_OPTIONS": 8})
    _guided_hover(sim)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 17) == ACCEPTED  # BRAKE
    sim.heartbeat = False
    assert sim.run(8, lambda: sim.mode() == "RTL")


def test_ardupilot_gcs_failsafe_follows_sysid_mygcs_only():
    sim = InProcessSim("ardupilot", params={"FS_GCS_ENABLE": 5, "MAV_GCS_SYSID": 250})
    _guided_hover(sim)
    sim.run(8)  # our heartbeats come from system 255: never the GCS the failsafe watches
    assert sim.mode() == "GUIDED" and sim.ap.gcs_last_heartbeat is None


def test_px4_offboard_loss_action_2_is_stabilized():
    sim = InProcessSim(params={"COM_OBL_RC_ACT": 2})
    sim.takeoff_px4()
    sim.offboard_px4(0.0, 0.0, -3.0)
    assert sim.set_mode_px4(6) == ACCEPTED
    sim.stream = None
    assert sim.run(3, lambda: sim.mode() != "OFFBOARD")
    assert sim.mode() == "STABILIZED"
