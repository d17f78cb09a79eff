"""Streaming that pays for drag (issue 15 §2): the plan's yaw rate reaches the autopilot as the
11th setpoint value, the acceleration sent is a + k·v with k per vehicle, and on the PX4-like
mock (its airframe has SIH's linear drag of 1 /s) the drag feed-forward removes the best-fit
lag the cascade otherwise leaves (≈ 0.5 s). Also: the monitor ignores a bus status that
contradicts the flight's own MAVLink telemetry (issue 11 §3).

Ports: from tests/ports.py.
"""

from __future__ import annotations

import json
import math
import os
import socket
import types

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from fly_support import fly_watched, mission_on_ports, out_and_back_plan, taskless
from mcap.reader import make_reader
from ports import free_block, free_port
from pymavlink.dialects.v20 import common as mavlink

from executor.analysis.analysis import analyze_file
from executor.bus.bus import Bus
from executor.bus.messages import VehicleStatus
from executor.flight.flight import FlightOptions, line_rows, sample_rows
from executor.monitor.monitor import Monitor, MonitorOptions
from planning.trajectory import VehicleTrajectory
from vehicles.driver import VehicleDriver
from vehicles.frames import Geodetic, LocalFrame
from vehicles.state import VehicleState

SPEEDUP = 5.0
NO_WANDER = {"*": ["--realism-off=wander"]}


def test_setpoints_carry_the_plans_yaw_rate_to_the_autopilot() -> None:
    t = np.arange(0, 41) * 0.05
    yaw = 0.5 * t - 1.0  # ψ̇ = 0.5 rad/s (ENU, counter-clockwise)
    traj = VehicleTrajectory("d", t, np.zeros((41, 3)), np.zeros((41, 3)), np.zeros((41, 3)),
                             yaw)
    rows = sample_rows(traj, np.array([-0.1, 0.0, 1.0, 2.0, 2.5]))
    assert rows.shape == (5, 11)
    assert np.allclose(rows[1:4, 10], 0.5) and rows[0, 10] == 0.0 and rows[4, 10] == 0.0
    # the transit's turn: ψ̇ (the feed-forward) is the derivative of the ψ sent, bounded in
    # rate and acceleration, from rest to rest
    turn = line_rows(np.zeros(3), np.array([1.0, 0, 0]), 0.0, 1.0, 1.0, 1.0, 0.05,
                     yaw_rate=0.8, yaw_accel=1.6)
    assert turn[0, 9] == 0.0 and turn[-1, 9] == pytest.approx(1.0)
    assert turn[0, 10] == 0.0 and turn[-1, 10] == 0.0
    assert np.all(np.abs(turn[:, 10]) <= 0.8 + 1e-9) and turn[:, 10].max() == pytest.approx(0.8)
    assert np.all(np.abs(np.diff(turn[:, 10])) <= 1.6 * 0.05 + 1e-9)
    assert np.allclose(np.gradient(turn[:, 9], 0.05)[1:-1], turn[1:-1, 10], atol=0.05)
    origin = Geodetic(47.0, 8.0, 400.0)
    frame = LocalFrame.between(origin, origin)
    ned = frame.rows_to_vehicle(rows)
    assert np.allclose(ned[1:4, 10], -0.5)  # NED: clockwise positive
    drv = VehicleDriver("d", f"udpin://127.0.0.1:{free_port()}", "px4", origin, sysid=1)
    drv.open()
    try:
        buf = drv.encode_setpoint(1000, ned[2])
    finally:
        drv.close()
    msg = mavlink.MAVLink(None).parse_char(buf)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert msg.type_mask == 0  # nothing ignored: p, v, a, ψ and ψ̇ all used
    assert msg.yaw_rate == pytest.approx(-0.5)


def _fly_out_and_back(tmp_path, case: str, options: FlightOptions, extra: dict,
                      k0: float | None = None):
    """The taskless out-and-back plan (1.5 m legs) flown on three PX4-like mocks, monitor ON,
    into ``tmp_path/case``; every vehicle safe at the end. Returns (flight, analysis)."""
    base = free_block(70)
    mission = taskless(mission_on_ports(base))
    if k0 is not None:
        mission = mission.model_copy(update={"vehicles": tuple(
            v.model_copy(update={"drag_feedforward": k0}) for v in mission.vehicles)})
    plan = out_and_back_plan(mission, dx=1.5)
    tmp = tmp_path / case
    tmp.mkdir()
    result, flight, _log, _m, states = fly_watched(plan, SPEEDUP, tmp, base + 50,
                                                   options=options, extra=extra)
    assert result.ok, (case, result.problems)
    assert all(s.safe for s in states.values())
    return flight, analyze_file(tmp / "flight.mcap")


@pytest.mark.slow
def test_drag_feedforward_removes_the_lag(tmp_path) -> None:
    """Legs of 1.5 m at up to 0.94 m/s (minimum jerk). Without the feed-forward the PX4-like
    mock lags its plan by the cascade's k_d/(K_p·K_v) ≈ 0.3–0.6 s (measured 0.41 s); with
    a + k·v (k from the mission's drag_feedforward 1.0, estimated on) k stays near the
    airframe's 1 /s and the best-fit lag drops to what the attitude and thrust response leaves
    on this jerky profile (0.10 s measured; the demo plan's is within ±0.05 s): within 0.15 s."""
    lags: dict[str, list[float]] = {}
    for case, options, k0 in (("off", FlightOptions(drag_feedforward=False), None),
                              ("on", FlightOptions(), 1.0)):
        flight, analysis = _fly_out_and_back(tmp_path, case, options, NO_WANDER, k0)
        lags[case] = [t.lag for t in analysis.safety.tracking]
        if case == "on":
            for vid, est in flight.drag_estimates().items():
                assert 0.6 <= est.k <= 1.4, (vid, est)
    assert min(lags["off"]) > 0.25, lags
    assert max(abs(x) for x in lags["on"]) <= 0.15, lags


def test_the_monitor_ignores_a_status_that_contradicts_the_link(turbine) -> None:
    """A status on the bus 5 m from where the flight's own MAVLink puts the vehicle (or
    disarmed while it is armed) is ignored, with one warning event until they agree again."""
    events: list[tuple[str, str]] = []
    state = VehicleState("uav1", position=np.array([0.0, 0.0, 2.0]),
                         velocity=np.zeros(3), position_time=10.0, armed=True)
    drv = types.SimpleNamespace(state=lambda: state, link=None)
    flight = types.SimpleNamespace(
        drivers={"uav1": drv}, clock=types.SimpleNamespace(now=lambda: 10.0, speedup=1.0),
        mission_time=lambda: 2.0,
        event=lambda kind, text, **kw: events.append((kind, text)))
    from planning.trajectory import Plan

    plan = Plan(mission=turbine, trajectories={
        v.id: VehicleTrajectory(v.id, np.array([0.0, 13.0]), np.zeros((2, 3)),
                                np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2))
        for v in turbine.vehicles}, assignment={}, feasible=True)
    bus = Bus.open(turbine.name, listen=[f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"])
    try:
        monitor = Monitor(flight, plan, bus, MonitorOptions(prebuild=False, replan=False))

        def status(p, armed=True) -> VehicleStatus:
            return VehicleStatus(vehicle="uav1", t_mission=2.0, position=p, velocity=(0, 0, 0),
                                 mode="OFFBOARD", armed=armed)

        assert monitor._contradicted("uav1", status((5.0, 0.0, 2.0)), 2.0)
        assert monitor._contradicted("uav1", status((5.0, 0.0, 2.0)), 2.0)
        assert monitor._contradicted("uav1", status((0.0, 0.0, 2.0), armed=False), 2.0)
        assert [k for k, _ in events] == ["bus_status_rejected"]
        assert "position" in events[0][1] and "uav1" in events[0][1]
        assert not monitor._contradicted("uav1", status((0.3, 0.0, 2.0)), 2.0)
        assert monitor._contradicted("uav1", status((0.0, 4.0, 2.0)), 2.0)
        assert [k for k, _ in events] == ["bus_status_rejected"] * 2
        monitor.close()
    finally:
        bus.close()
    assert math.isfinite(monitor.threshold)


@pytest.mark.slow
def test_velocity_bias_feedforward_holds_the_estimate_on_the_plan(tmp_path) -> None:
    """The PX4-like mock with PX4 SIH's inconsistent estimate (``--realism-on=velocity_bias``:
    the velocity estimate alone reads ~0.35 m/s off, the position estimate follows the truth)
    holds its position estimate b/K_p off the setpoint when the ground station sends the
    plan's velocity; with the velocity-estimate feed-forward v + b̂ (on by default) the
    estimate tracks the plan again, and the log has the estimate at 1 Hz."""
    extra = {"*": ["--realism-off=wander", "--realism-on=velocity_bias"]}
    medians: dict[str, list[float]] = {}
    for case, options in (("off", FlightOptions(velocity_bias_feedforward=False)),
                          ("on", FlightOptions())):
        flight, analysis = _fly_out_and_back(tmp_path, case, options, extra)
        medians[case] = [t.median for t in analysis.safety.tracking]
        # the bias is there either way: the velocity estimate against the GNSS velocity
        assert min(v.error_median for v in analysis.estimator.velocities) > 0.1, case
        if case == "on":
            for vid, est in flight.velocity_bias.items():
                assert est.estimate().resets == 0, vid
            with open(tmp_path / case / "flight.mcap", "rb") as fh:
                rows = [json.loads(m.data) for _s, _c, m in make_reader(fh).iter_messages(
                    topics=["/vehicles/uav1/velocity_bias"])]
            assert len(rows) >= 5 and max(math.hypot(r["north"], r["east"]) for r in rows) > 0.1
    assert min(medians["off"]) > 0.15, medians
    assert max(medians["on"]) < 0.6 * min(medians["off"]), medians
