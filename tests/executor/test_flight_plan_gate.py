"""The plan gate on hand-made bad plans: one line per reason naming vehicle, time and figure;
``fly`` / ``dry-run`` refuse them with exit 2 before connecting or starting a mock."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fly_support import mission_on_ports, out_and_back, out_and_back_plan
from ports import free_block

from executor.cli.main import main
from executor.flight.plan_gate import (
    check_plan,
    check_vehicle_limits,
    plan_yaw_rates,
    replan_caps,
)
from planning.mission import Limits
from planning.plan_io import write_plan
from planning.replan import AutopilotLimits as ReplanCaps
from planning.trajectory import Plan, VehicleTrajectory
from vehicles.autopilots import PX4, ArduPilot

PX4_PARAMS = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
              "MPC_ACC_HOR_MAX": 5.0, "MPC_ACC_UP_MAX": 4.0, "MPC_ACC_DOWN_MAX": 3.0,
              "COM_OF_LOSS_T": 1.0, "MC_YAWRATE_MAX": 200.0, "MPC_YAWRAUTO_MAX": 60.0}
AP_PARAMS = {"WPNAV_SPEED": 500, "WPNAV_SPEED_UP": 250, "WPNAV_SPEED_DN": 150,
             "WPNAV_ACCEL": 250, "WPNAV_ACCEL_Z": 100, "GUID_TIMEOUT": 3,
             "ATC_RATE_Y_MAX": 0.0, "ATC_ACCEL_Y_MAX": 27000.0, "ATC_SLEW_YAW": 6000.0}


@pytest.fixture
def plan() -> Plan:
    return out_and_back_plan(mission_on_ports(free_block(70)))


def _with(plan: Plan, vid: str, **arrays) -> Plan:
    traj = plan.trajectories[vid]
    fields = {name: np.array(getattr(traj, name), copy=True)
              for name in ("t", "p", "v", "a", "yaw")}
    fields.update(arrays)
    new = VehicleTrajectory(vid, fields["t"], fields["p"], fields["v"], fields["a"],
                            fields["yaw"])
    return replace(plan, trajectories={**plan.trajectories, vid: new})


def _lines(result) -> list[str]:
    return [p.text for p in result.problems]


def test_a_good_plan_passes(plan) -> None:
    result = check_plan(plan)
    assert result.ok, _lines(result)
    assert not result.warnings


def test_not_feasible_is_refused_unless_allowed(plan) -> None:
    bad = replace(plan, feasible=False, robustness=-0.25,
                  stats={"failing_specs": ["hm.uav2"]})
    result = check_plan(bad)
    (line,) = _lines(result)
    assert "not marked feasible" in line and "-0.250" in line and "hm.uav2" in line
    assert "--allow-infeasible" in line
    allowed = check_plan(bad, allow_infeasible=True)
    assert allowed.ok and len(allowed.warnings) == 1 and "--allow-infeasible" in \
        allowed.warnings[0]


def test_non_finite_values_name_the_vehicle_and_sample(plan) -> None:
    p = np.array(plan.trajectories["uav2"].p)
    p[37, 1] = math.nan
    v = np.array(plan.trajectories["uav2"].v)
    v[12, 0] = math.inf
    (l1, l2) = _lines(check_plan(_with(plan, "uav2", p=p, v=v)))
    assert l1 == "uav2: p[37] is not finite ([1.2 nan 1. ])" or l1.startswith("uav2: p[37]")
    assert l2.startswith("uav2: v[12] is not finite")


def test_time_running_backwards_is_refused(plan) -> None:
    t = np.array(plan.trajectories["uav1"].t)
    t[100] = t[98]
    (line,) = _lines(check_plan(_with(plan, "uav1", t=t)))
    assert line == "uav1: time does not increase at sample 99 (t=4.950 s after 4.900 s)" \
        or ("uav1: time does not increase at sample" in line and "4.9" in line), line
    late = np.array(plan.trajectories["uav1"].t) + 0.5
    (line,) = _lines(check_plan(_with(plan, "uav1", t=late)))
    assert "starts at t=0.500 s" in line


def test_a_plan_moved_500_m_and_huge_values(plan) -> None:
    moved = np.array(plan.trajectories["uav3"].p) + np.array([500.0, 0.0, 0.0])
    lines = _lines(check_plan(_with(plan, "uav3", p=moved)))
    ws = [x for x in lines if "outside the workspace" in x]
    assert len(ws) == 1 and ws[0].startswith("uav3: 261 sample(s) outside the workspace")
    assert "496.00 m outside" in ws[0] or "m outside at t=" in ws[0]
    assert any("outside its home box" in x for x in lines)
    huge = np.array(plan.trajectories["uav3"].p)
    huge[50] = [1e300, 0.0, 1.0]
    lines = _lines(check_plan(_with(plan, "uav3", p=huge)))
    assert any(x.startswith("uav3: 1 sample(s) outside the workspace") and "t=2.50 s" in x
               for x in lines), lines
    assert any("velocity implied by the positions" in x for x in lines), lines


def test_speeds_and_accelerations_above_the_mission_limits_asymmetric(plan) -> None:
    m = plan.mission
    # descent limited to 0.5 m/s, climb 1.0 m/s (asymmetric vertical bounds)
    v2 = m.vehicles[1]
    lim = Limits.model_validate({"velocity": {"min": [-1.0, -0.7, -0.5],
                                              "max": [1.0, 0.7, 1.0]},
                                 "acceleration": {"min": [-1.0, -0.7, -1.0],
                                                  "max": [1.0, 0.7, 1.0]}})
    m2 = m.model_copy(update={"vehicles": (m.vehicles[0], v2.model_copy(
        update={"limits": lim, "relaxed_limits": None}), m.vehicles[2])})
    base = replace(plan, mission=m2)
    traj = base.trajectories["uav2"]
    n = len(traj.t)
    ts = m.ts
    # a 1 m descent and climb back at 0.8 m/s: fine going up, too fast going down
    k0, k1 = 40, 40 + int(round(1.0 / 0.8 / ts))
    vz = np.zeros(n)
    vz[k0:k1] = -0.8
    vz[k1:2 * k1 - k0] = 0.8
    z = np.array(traj.p[:, 2]) + np.concatenate([[0.0], np.cumsum(vz[:-1] * ts)])
    p = np.array(traj.p)
    p[:, 2] = z
    v = np.array(traj.v)
    v[:, 2] = vz
    a = np.array(traj.a)
    a[k0, 2] = -3.0  # one spike, beyond max(|a|) = 1 m/s²
    lines = _lines(check_plan(_with(base, "uav2", p=p, v=v, a=a)))
    vel = [x for x in lines if x.startswith("uav2: velocity z")]
    assert len(vel) == 1 and "-0.800 m/s" in vel[0] and "-0.500 m/s" in vel[0], lines
    assert "vehicles[1].limits.velocity.min[2]" in vel[0] and f"t={k0 * ts:.2f} s" in vel[0]
    acc = [x for x in lines if x.startswith("uav2: acceleration z")]
    assert len(acc) == 1 and "-3.000 m/s²" in acc[0], lines



def test_an_overshoot_within_the_numeric_tolerance_passes(plan) -> None:
    """A 1e-6 overshoot of the 1 m/s limit (solvers meet bounds to ~1e-8, not exactly) passes;
    1 % does not."""
    m = plan.mission
    start = np.asarray(m.vehicle("uav1").start, float)
    for excess, ok in ((1e-6, True), (1e-2, False)):
        # minimum-jerk move of dx in 4 s: peak speed 1.875·dx/4 = 1 + excess
        dx = 4.0 * (1.0 + excess) / 1.875
        traj = out_and_back("uav1", start, m.ts, m.horizon, np.array([dx, 0.0, 0.0]),
                            hover=1.0, move=4.0)
        assert abs(traj.v[:, 0].max() - (1.0 + excess)) < 1e-3 * excess + 1e-9
        result = check_plan(replace(plan, trajectories={**plan.trajectories, "uav1": traj}))
        assert result.ok is ok, _lines(result)


def test_positions_that_jump_although_v_says_rest(plan) -> None:
    p = np.array(plan.trajectories["uav1"].p)
    p[80:, 0] += 0.3  # 0.3 m in one 0.05 s step: 6 m/s
    lines = _lines(check_plan(_with(plan, "uav1", p=p)))
    assert any(x.startswith("uav1: velocity implied by the positions x +6.5") for x in lines), \
        lines


def test_an_embedded_mission_that_does_not_validate(plan) -> None:
    m = plan.mission
    bad_vehicle = m.vehicles[0].model_copy(update={"start": (3.9, 3.4, 1.0)})  # not in home
    bad = replace(plan, mission=m.model_copy(update={"vehicles": (bad_vehicle,
                                                                  *m.vehicles[1:])}))
    lines = _lines(check_plan(bad))
    assert lines[0].startswith("embedded mission: vehicles[0].start:"), lines


def test_trajectories_missing_or_unknown(plan) -> None:
    trajs = dict(plan.trajectories)
    trajs["uav9"] = trajs.pop("uav3")
    lines = _lines(check_plan(replace(plan, trajectories=trajs)))
    assert "uav9: a trajectory for a vehicle the mission does not have" in lines
    assert "uav3: no trajectory for this vehicle" in lines


def test_the_vehicles_own_limits(plan) -> None:
    """PX4 MPC_Z_VEL_MAX_DN 1.5 m/s against a plan descending at 2.0 m/s (issue 10)."""
    px4 = PX4().limits_from_parameters(PX4_PARAMS)
    assert px4.down_speed == 1.5 and px4.names["down_speed"] == "MPC_Z_VEL_MAX_DN"
    v = np.array(plan.trajectories["uav1"].v)
    v[60, 2] = -2.0
    fast = _with(plan, "uav1", v=v)
    (line,) = [str(p) for p in check_vehicle_limits(fast, {"uav1": px4})]
    assert line == "uav1: MPC_Z_VEL_MAX_DN = 1.5 m/s: the plan's descent rate is 2.00 m/s " \
                   "at t=3.00 s"
    assert not check_vehicle_limits(plan, {"uav1": px4})
    # ArduPilot reports cm/s and cm/s²; WPNAV_ACCEL_Z bounds both ways
    ap = ArduPilot().limits_from_parameters(AP_PARAMS)
    assert (ap.horizontal_speed, ap.up_speed, ap.down_speed) == (5.0, 2.5, 1.5)
    assert ap.up_accel == ap.down_accel == 1.0 and ap.names["up_accel"] == "WPNAV_ACCEL_Z"
    a = np.array(plan.trajectories["uav2"].a)
    a[30, :2] = [2.0, 1.8]  # ‖(a_x, a_y)‖ = 2.69 > WPNAV_ACCEL 2.5 m/s²
    (line,) = [str(p) for p in check_vehicle_limits(_with(plan, "uav2", a=a), {"uav2": ap})]
    # the parameter's value as the autopilot holds it (cm/s²), then in SI
    assert line.startswith("uav2: WPNAV_ACCEL = 250 (2.50 m/s²): the plan's horizontal "
                           "acceleration is 2.69 m/s²"), line
    # through check_plan as its optional input
    assert any("MPC_Z_VEL_MAX_DN" in p.text
               for p in check_plan(fast, vehicle_limits={"uav1": px4}).problems)


def _spinning(plan: Plan, vid: str, deg_per_s: float, t0: float, t1: float) -> Plan:
    """``vid``'s plan with its heading turning at ``deg_per_s`` between t0 and t1."""
    traj = plan.trajectories[vid]
    t = np.asarray(traj.t)
    turned = np.radians(deg_per_s) * (np.clip(t, t0, t1) - t0)
    return _with(plan, vid, yaw=np.asarray(traj.yaw) + turned)


def test_a_yaw_rate_above_the_vehicles_is_refused_naming_parameter_and_figure(plan) -> None:
    """PX4 bounds an offboard heading with MC_YAWRATE_MAX (the rate controller); lowered to
    60 deg/s it refuses a plan turning at 90 deg/s, naming vehicle, parameter, value and the
    plan's figure; the default 200 deg/s passes it."""
    px4 = PX4().limits_from_parameters({**PX4_PARAMS, "MC_YAWRATE_MAX": 60.0})
    spin = _spinning(plan, "uav1", 90.0, 2.0, 4.0)
    assert np.degrees(np.abs(plan_yaw_rates(spin.trajectories["uav1"]))).max() == \
        pytest.approx(90.0, rel=1e-6)
    (line,) = [str(p) for p in check_vehicle_limits(spin, {"uav1": px4})]
    assert line.startswith("uav1: MC_YAWRATE_MAX = 60 °/s: the plan's yaw rate is 90.00 °/s "
                           "at t="), line
    assert not check_vehicle_limits(spin, {"uav1": PX4().limits_from_parameters(PX4_PARAMS)})
    # MPC_YAWRAUTO_MAX (60 deg/s) slews PX4's automatic modes only: it does not refuse
    assert "MPC_YAWRAUTO_MAX" not in line
    # ArduCopter GUIDED clamps the heading rate at ATC_SLEW_YAW (6000 cdeg/s) when
    # ATC_RATE_Y_MAX is 0 (input_thrust_vector_heading_rad); a smaller ATC_RATE_Y_MAX binds
    ap = ArduPilot().limits_from_parameters(AP_PARAMS)
    (line,) = [str(p) for p in check_vehicle_limits(spin, {"uav1": ap}) if "yaw rate" in str(p)]
    assert line.startswith("uav1: ATC_SLEW_YAW = 6000 (60.00 °/s): the plan's yaw rate is "
                           "90.00 °/s"), line
    ap45 = ArduPilot().limits_from_parameters({**AP_PARAMS, "ATC_RATE_Y_MAX": 45.0})
    (line,) = [str(p) for p in check_vehicle_limits(spin, {"uav1": ap45})
               if "yaw rate" in str(p)]
    assert line.startswith("uav1: ATC_RATE_Y_MAX = 45 °/s: the plan's yaw rate is 90.00 °/s")


def test_a_heading_across_pi_is_not_a_fast_turn(plan) -> None:
    """ψ wrapping from +179° to −179° is a 2° step, not a 358° one (unwrapped differences)."""
    traj = plan.trajectories["uav1"]
    t = np.asarray(traj.t)
    yaw = np.radians(179.0) + np.radians(1.0) * t  # 1 deg/s through ±180°
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    px4 = PX4().limits_from_parameters({**PX4_PARAMS, "MC_YAWRATE_MAX": 5.0})
    assert not check_vehicle_limits(_with(plan, "uav1", yaw=yaw), {"uav1": px4})


def test_the_replanners_caps_come_from_the_vehicles_limits() -> None:
    """The monitor's path: the vehicle's limits -> plain numbers -> the replanner's caps, which
    bring a mission's relaxed limits within the autopilot's (per axis: horizontal / √2)."""
    m = mission_on_ports(free_block(70))
    lim = ArduPilot().limits_from_parameters(
        {**AP_PARAMS, "WPNAV_SPEED": 200, "WPNAV_SPEED_DN": 150, "WPNAV_ACCEL_Z": 150})
    caps = replan_caps(lim)
    assert caps == pytest.approx({"horizontal_speed": 2.0, "up_speed": 2.5, "down_speed": 1.5,
                                  "horizontal_accel": 2.5, "up_accel": 1.5, "down_accel": 1.5})
    relaxed = m.vehicle("uav2").replan_limits
    r = ReplanCaps(**caps).cap(relaxed)
    assert r.velocity.max[0] == pytest.approx(min(relaxed.velocity.max[0], 2.0 / math.sqrt(2)))
    assert r.velocity.min[2] == pytest.approx(max(relaxed.velocity.min[2], -1.5))
    assert r.acceleration.max[2] == pytest.approx(min(relaxed.acceleration.max[2], 1.5))
    assert r.acceleration.min[2] == pytest.approx(max(relaxed.acceleration.min[2], -1.5))


# ---- through the command line: exit 2 before connecting ------------------------------------------


def test_fly_and_dry_run_refuse_a_bad_plan_with_every_reason_on_one_line(tmp_path: Path, plan,
                                                                         capsys) -> None:
    """The bad-input contract is one line on stderr (the corpus checks it): the file once,
    then every reason, separated by '; '."""
    p = np.array(plan.trajectories["uav3"].p) + np.array([500.0, 0.0, 0.0])
    bad = replace(_with(plan, "uav3", p=p), feasible=False)
    path = write_plan(bad, tmp_path / "bad.mcap")
    for command in ("fly", "dry-run"):
        assert main([command, str(path), "--log", str(tmp_path / "x.mcap")]) == 2
        captured = capsys.readouterr()
        err = captured.err.strip().splitlines()
        assert len(err) == 1, err
        line = err[0]
        assert line.startswith(f"executor {command}: refused: {path}: "), line
        reasons = line[len(f"executor {command}: refused: {path}: "):].split("; ")
        assert len(reasons) >= 3, reasons
        assert any("not marked feasible" in r for r in reasons)
        assert any(r.startswith("uav3:") and "outside the workspace" in r for r in reasons)
        assert "starting" not in captured.out  # no mock was started
        assert not (tmp_path / "x.mcap").exists()  # nothing half-written
