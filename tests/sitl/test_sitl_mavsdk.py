"""MAVSDK (the native 4.x binding) as an independent client of the mock.

MAVSDK must discover each vehicle, receive its telemetry, arm, take off and hold offboard
position control through its own Action, Telemetry, Offboard (and Param-backed) plugins.
MAVSDK's timeouts and its 20 Hz offboard stream are in wall time, so this runs at x2: the
stream is then 10 Hz of simulated time, above PX4's 2 Hz offboard requirement.
"""

from __future__ import annotations

import math
import time

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="the mavsdk binding is not installed")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action, ActionResult  # noqa: E402
from mavsdk.plugins.offboard import Offboard, OffboardResult, PositionNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

from sitl_mock.geo import MapProjection  # noqa: E402

SPEEDUP = 2.0


def wait_until(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.fixture
def sdk():
    s = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    yield s
    s.destroy()


def test_mavsdk_discovers_flies_and_holds_offboard(fleet_factory, sdk):
    # the estimator wander of real PX4 (0.3 m) is off: this checks the protocol with MAVSDK,
    # and holds the offboard target to 0.1 m (the wander has its own tests)
    fleet = fleet_factory(2, speedup=SPEEDUP, ready_delay=1.0,
                          extra_args=("--realism-off", "wander,landing_drift"))
    for url in fleet.urls:
        assert sdk.add_any_connection(url) == mavsdk.ConnectionResult.SUCCESS
    wait_until(lambda: sdk.system_count() == 2, 60, "two systems")
    systems = {s.get_system_id(): s for s in sdk.get_systems()}
    assert set(systems) == {1, 2}
    wait_until(lambda: all(s.is_connected() and s.has_autopilot() for s in systems.values()),
               60, "autopilots connected")

    tels = {sid: Telemetry(s) for sid, s in systems.items()}
    for sid, tel in tels.items():
        wait_until(lambda t=tel: t.health().is_global_position_ok
                   and t.health().is_home_position_ok and t.health().is_armable, 60,
                   f"health of {sid}")
        home = tel.home()
        spec = fleet.specs[sid - 1]
        assert home.latitude_deg == pytest.approx(spec.home[0], abs=1e-7)
        assert home.longitude_deg == pytest.approx(spec.home[1], abs=1e-7)
        assert tel.landed_state() == LandedState.ON_GROUND and not tel.armed()
        assert tel.flight_mode() == FlightMode.HOLD
    # the two homes are 5 m apart and each vehicle reports its own
    a, b = tels[1].home(), tels[2].home()
    _, east = MapProjection(a.latitude_deg, a.longitude_deg).project(b.latitude_deg,
                                                                    b.longitude_deg)
    assert east == pytest.approx(5.0, abs=0.05)

    sys1 = systems[1]
    tel, action, offboard = tels[1], Action(sys1), Offboard(sys1)
    assert tel.set_rate_position(5.0).name == "SUCCESS"  # SET_MESSAGE_INTERVAL
    assert action.set_takeoff_altitude(3.5) == ActionResult.SUCCESS  # param protocol
    assert action.get_takeoff_altitude() == pytest.approx(3.5)
    assert action.arm() == ActionResult.SUCCESS
    wait_until(tel.armed, 60, "armed")
    assert action.takeoff() == ActionResult.SUCCESS
    wait_until(lambda: tel.position().relative_altitude_m > 3.3, 60, "takeoff")
    wait_until(lambda: tel.flight_mode() == FlightMode.HOLD and tel.in_air(), 60, "hold")

    offboard.set_position_ned(PositionNedYaw(2.0, -1.5, -4.0, 90.0))
    time.sleep(1.2 / SPEEDUP + 0.3)  # the stream must run > 1 s (simulated) first
    assert offboard.start() == OffboardResult.SUCCESS
    wait_until(offboard.is_active, 60, "offboard active")
    wait_until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 60, "offboard in heartbeat")

    def near_target() -> bool:
        p = tel.position_velocity_ned().position
        return math.dist((p.north_m, p.east_m, p.down_m), (2.0, -1.5, -4.0)) < 0.1

    def settled() -> bool:
        v = tel.position_velocity_ned().velocity
        return near_target() and math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) < 0.05

    # PX4 on SIH's drag overshoots a step a little and its integrator pulls it back
    wait_until(settled, 60, "settle on the offboard target")
    time.sleep(2.0)  # hold it
    assert near_target()
    assert tel.attitude_euler().yaw_deg == pytest.approx(90.0, abs=2.0)
    assert tel.landed_state() == LandedState.IN_AIR

    assert offboard.stop() == OffboardResult.SUCCESS
    wait_until(lambda: tel.flight_mode() == FlightMode.HOLD, 60, "hold after offboard")
    assert action.land() == ActionResult.SUCCESS
    wait_until(lambda: not tel.armed(), 30, "landed and disarmed")
    assert tel.landed_state() == LandedState.ON_GROUND
    # the other vehicle never moved
    p2 = tels[2].position_velocity_ned().position
    assert (p2.north_m, p2.east_m, p2.down_m) == (0.0, 0.0, 0.0)


def test_mavsdk_with_the_ardupilot_flavour(fleet_factory, sdk):
    # no offboard stream is needed in GUIDED (position targets do not time out): x4 is fine
    fleet = fleet_factory(1, autopilot="ardupilot", speedup=4.0, ready_delay=1.0,
                          extra_args=("--param", "RTL_ALT=600"))
    assert sdk.add_any_connection(fleet.urls[0]) == mavsdk.ConnectionResult.SUCCESS
    wait_until(lambda: sdk.system_count() == 1, 60, "the system")
    system = sdk.get_systems()[0]
    tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
    # ArduPilot streams nothing until asked: MAVSDK asks with SET_MESSAGE_INTERVAL
    for set_rate in (tel.set_rate_position, tel.set_rate_home, tel.set_rate_in_air,
                     tel.set_rate_landed_state, tel.set_rate_position_velocity_ned,
                     tel.set_rate_health):  # SYS_STATUS and EKF_STATUS_REPORT
        assert set_rate(5.0).name == "SUCCESS"
    wait_until(lambda: tel.health().is_global_position_ok and tel.health().is_armable, 60,
               "health")
    assert tel.flight_mode() == FlightMode.STABILIZED
    assert action.arm() == ActionResult.SUCCESS
    assert action.takeoff() == ActionResult.SUCCESS  # MAVSDK: GUIDED, then NAV_TAKEOFF
    wait_until(lambda: tel.position().relative_altitude_m > 1.8, 60, "takeoff")
    offboard.set_position_ned(PositionNedYaw(3.0, 2.0, -4.0, 0.0))
    time.sleep(0.5)
    assert offboard.start() == OffboardResult.SUCCESS

    def near(n, e, d, tol=0.1) -> bool:
        p = tel.position_velocity_ned().position
        return math.dist((p.north_m, p.east_m, p.down_m), (n, e, d)) < tol

    wait_until(lambda: near(3.0, 2.0, -4.0), 60, "reach the guided target")
    assert offboard.stop() == OffboardResult.SUCCESS
    assert action.return_to_launch() == ActionResult.SUCCESS
    wait_until(lambda: not tel.armed(), 40, "RTL, land and disarm")
    assert near(0.0, 0.0, 0.0, 0.3) and tel.landed_state() == LandedState.ON_GROUND
