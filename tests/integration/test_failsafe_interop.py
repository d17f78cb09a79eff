"""The link-loss failsafe across the boundary: the stock setting read (none), a land failsafe
set before arming and restored after, and what it does when the ground station dies."""

from __future__ import annotations

import pytest
from interop import Flying, connect, fleet, specs, wait_for

from vehicles.params import ParamError


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_stock_failsafe_is_none_and_set_restore_round_trips(autopilot):
    with fleet(specs(1, autopilot)) as f:
        drv = connect(f.urls[0], autopilot)
        try:
            stock = drv.read_link_failsafe()
            change = drv.set_link_failsafe("land", gcs_timeout=6)
            with pytest.raises(ParamError, match="uav1: .*outside"):
                drv.set_link_failsafe("land", gcs_timeout=1000)
            with pytest.raises(ParamError, match="uav1: link-loss action 'sing'"):
                drv.set_link_failsafe("sing")
            drv.restore_parameters(change.previous)
            restored = drv.read_link_failsafe()
        finally:
            drv.close()
    assert not stock.gcs_loss_enabled and stock.gcs_loss_action == "none"
    assert any("does nothing" in line for line in stock.explain())
    assert change.changed and change.now.gcs_loss_action == "land"
    assert change.now.gcs_loss_timeout == 6
    if autopilot == "px4":
        assert stock.offboard_loss_action == "position" and stock.offboard_loss_timeout == 1
        assert change.now.offboard_loss_action == "land"
        assert change.previous == {"NAV_DLL_ACT": 0, "COM_OBL_RC_ACT": 0, "COM_DL_LOSS_T": 10}
    else:
        # FS_OPTIONS 16 (ArduCopter's default) keeps BRAKE hovering after a GCS loss: cleared,
        # and 8 set (a landing in progress continues)
        assert "BRAKE" in stock.ignored_in
        assert change.now.parameters["FS_OPTIONS"] == 8 and "BRAKE" not in change.now.ignored_in
        assert change.previous == {"FS_OPTIONS": 16, "FS_GCS_TIMEOUT": 5, "FS_GCS_ENABLE": 0}
    assert restored.parameters == stock.parameters


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_dead_ground_station_lands_a_vehicle_with_the_land_failsafe(autopilot):
    """The ground station dies mid-flight (setpoints and heartbeats stop; we only listen):
    PX4 lands on its offboard-loss fallback (COM_OBL_RC_ACT 4 after COM_OF_LOSS_T),
    ArduPilot holds in GUIDED and lands on its GCS failsafe (FS_GCS_ENABLE 5)."""
    with fleet(specs(1, autopilot)) as f:
        drv = connect(f.urls[0], autopilot)
        try:
            drv.set_link_failsafe("land", gcs_timeout=5)
            with Flying(drv, altitude=3.0) as fly:
                fly.stream.stop()  # the ground station dies ...
                drv.link.send_heartbeats = False  # ... we keep listening only
                wait_for(lambda: drv.state().mode == drv.autopilot.land_mode,
                         "the failsafe landing")
                wait_for(lambda: not drv.state().armed, "disarmed on the ground")
                assert drv.state().on_ground
        finally:
            drv.close()
