"""Helpers for the fly tests: simple plans within the limits, mocks on distinct ports.

Each test takes its base from tests/ports.py: ``free_block(70)`` spans the vehicles' ports
base + i, the mocks' own base + 40 + i (dry_run.LOCAL_PORT_OFFSET), the test's bus at base + 50
and a GCS at base + 60."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from executor.cli.commands.dry_run import MockFleetProcesses, MockSpec, mock_specs
from planning.mission import Mission, load_mission
from planning.trajectory import Plan, TaskVisit, VehicleTrajectory

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "wind_turbine.yaml"
# s of vehicle time from arming to mission time 0 on the PX4 mock, the estimator's hover wander
# off (--realism-off=wander), for the hover plans (out_and_back_plan): offboard entry, PX4's
# takeoff ramp MPC_TKO_RAMP_T, the climb holding the takeoff heading, the turn to the first
# sample's yaw in the air, the 1 s averaged arrival gate — where a faults file on the mock's
# arming clock finds mission time 0 (checked by check_arming_offset in the tests that rely on
# it); 7.21–7.22 measured (5.55 while the turn was flown during the climb). With the wander on
# the gate passes whenever the wandering estimate happens to be within its tolerance (7.5–8.3 s
# measured): a test that places a fault on this clock flies with the wander off
ARMING_TO_MISSION_NO_WANDER = 7.22
# (flights whose monitor makes the mission clock wait for the replanner start later, by as
# long as the solvers take: tests that place faults on this clock fly with
# MonitorOptions(wait_for_solvers=False))
#: the built-in plan, wander off: its first samples face the first targets, a turn of up to
#: 180° from the takeoff heading, made in the air after the climb (transit_rows) at the
#: transit's bounded yaw rate and acceleration, before the arrival gate (heading within 10°,
#: turning < 10°/s) passes (10.96–10.99 measured; 5.55 or 6.7 before the turn was taken out
#: of the climb, by whether the heading gate passed during an overshoot)
ARMING_TO_MISSION_TURBINE_NO_WANDER = 10.97


def check_arming_offset(log, tolerance: float = 0.6,
                        expected: float = ARMING_TO_MISSION_NO_WANDER) -> None:
    """The faults were placed with ``expected`` (ARMING_TO_MISSION_NO_WANDER): check the flight
    kept to it."""
    armed = log.events_of("armed")
    assert armed, "no armed event"
    offset = -armed[0].t
    assert abs(offset - expected) < tolerance, (
        f"arming is now {offset:.2f} s before mission time 0: update ARMING_TO_MISSION_*")


def quintic(s0: float, s1: float, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest-to-rest minimum-jerk blend s(τ), τ ∈ [0, 1] → (s, ds/dτ, d²s/dτ²)."""
    tau = np.clip(tau, 0.0, 1.0)
    d = s1 - s0
    s = s0 + d * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    ds = d * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)
    dds = d * (60 * tau - 180 * tau**2 + 120 * tau**3)
    return s, ds, dds


def out_and_back(vehicle_id: str, start: np.ndarray, ts: float, horizon: float,
                 offset: np.ndarray, yaw: float = 0.3, hover: float = 2.0,
                 move: float = 3.0) -> VehicleTrajectory:
    """Hover at ``start``, move by ``offset`` in ``move`` s (minimum jerk), hover, come back,
    hover until ``horizon``."""
    n = int(round(horizon / ts))
    t = np.arange(n + 1) * ts
    p = np.repeat(np.asarray(start, float)[None, :], n + 1, axis=0)
    v = np.zeros_like(p)
    a = np.zeros_like(p)
    for t0, sign in ((hover, 1.0), (2 * hover + move, -1.0)):
        mask = t >= t0
        tau = (t[mask] - t0) / move
        s, ds, dds = quintic(0.0, 1.0, tau)
        if sign > 0:
            p[mask] = start + np.outer(s, offset)
        else:
            p[mask] = start + offset - np.outer(s, offset)
        v[mask] += sign * np.outer(ds / move, offset) * (tau[:, None] < 1.0)
        a[mask] += sign * np.outer(dds / move**2, offset) * (tau[:, None] < 1.0)
    return VehicleTrajectory(vehicle_id, t, p, v, a, np.full(n + 1, yaw))


def out_and_back_plan(mission: Mission, dx: float = 1.0) -> Plan:
    """Every vehicle: hover at its start, 1 m along +x, back, hover (within the limits)."""
    trajectories = {}
    assignment = {}
    for i, veh in enumerate(mission.vehicles):
        start = np.asarray(veh.start, float)
        trajectories[veh.id] = out_and_back(veh.id, start, mission.ts, mission.horizon,
                                            np.array([dx, 0.0, 0.0]), yaw=0.3 + 0.4 * i)
        assignment[veh.id] = [TaskVisit("out", "target", 2.0, 5.0, 7.0)]
    return Plan(mission=mission, trajectories=trajectories, assignment=assignment,
                feasible=True)


def mission_on_ports(base_port: int, autopilot: str | list[str] = "px4",
                     starts: list[tuple[float, float, float]] | None = None) -> Mission:
    """The wind-turbine mission with vehicle URLs udpin://127.0.0.1:base+i."""
    m = load_mission(SCENARIO)
    vehicles = []
    for i, v in enumerate(m.vehicles):
        ap = autopilot if isinstance(autopilot, str) else autopilot[i]
        changes: dict = {"url": f"udpin://127.0.0.1:{base_port + i}", "autopilot": ap,
                         "sysid": i + 1}
        if ap != v.autopilot:  # the scenario's drag feed-forward is PX4 SIH's: use the mock
            from sitl_mock.config import default_quad  # airframe's own for another flavour

            changes["drag_feedforward"] = default_quad(ap).drag_xy
        if starts is not None:
            changes["start"] = starts[i]
        vehicles.append(v.model_copy(update=changes))
    return m.model_copy(update={"vehicles": tuple(vehicles)})


def taskless(mission: Mission) -> Mission:
    """The mission without targets and blades: hover plans satisfy it (ws, obs, dis, hm)."""
    return mission.model_copy(update={"targets": (), "blades": ()})


def end_states(plan: Plan, urls: dict[str, str] | None = None,
               signing_keys: dict | None = None) -> dict:
    """Ask every mock of ``plan`` how it is now (armed? on the ground?), on a fresh link."""
    from executor.flight.endstate import probe_all

    urls = urls or {}
    return probe_all([(v.id, urls.get(v.id, v.url), v.autopilot, v.sysid)
                      for v in plan.mission.vehicles], signing_keys=signing_keys)


def start_mocks(plan: Plan, speedup: float, tmp: Path | None = None,
                extra: dict[str, list[str]] | None = None,
                homes: dict[str, tuple[float, float, float]] | None = None,
                setpoint_logs: bool = False, signing_keys: dict | None = None,
                lockstep: bool = True) -> tuple[MockFleetProcesses, list[MockSpec]]:
    specs = mock_specs(plan, speedup)
    for s in specs:
        if signing_keys:
            s.signing_key = signing_keys.get(s.vehicle_id)
        if extra:
            s.extra = list(extra.get(s.vehicle_id, [])) + list(extra.get("*", []))
        if homes and s.vehicle_id in homes:
            s.home = homes[s.vehicle_id]
        if setpoint_logs and tmp is not None:
            s.setpoint_log = str(tmp / f"setpoints-{s.vehicle_id}.txt")
    fleet = MockFleetProcesses([replace(s) for s in specs], lockstep=lockstep).start()
    return fleet, specs


def deviation(log_vehicle, traj: VehicleTrajectory, t0: float = 0.0,
              t1: float | None = None) -> float:
    """Largest distance between the flown positions and the plan over mission times [t0, t1]."""
    t1 = traj.t[-1] if t1 is None else t1
    mask = (log_vehicle.t >= t0) & (log_vehicle.t <= t1)
    tt = log_vehicle.t[mask]
    planned = np.column_stack([np.interp(tt, traj.t, traj.p[:, j]) for j in range(3)])
    err = np.linalg.norm(log_vehicle.position[mask] - planned, axis=1)
    return float(err.max()) if len(err) else math.inf


def fly_with_mocks(plan: Plan, speedup: float, tmp: Path, *, options=None,
                   extra: dict[str, list[str]] | None = None,
                   homes: dict[str, tuple[float, float, float]] | None = None,
                   setpoint_logs: bool = False, setup=None, flight_class=None,
                   probe: dict | None = None, before_probe=None,
                   flight_kwargs: dict | None = None, signing_keys: dict | None = None,
                   lockstep: bool = True, mock_speedup: float | None = None):
    """Start one mock per vehicle, fly ``plan`` in-process, stop the mocks.

    ``setup(flight)`` runs before the flight (to add hooks); ``flight_class`` replaces
    :class:`executor.flight.flight.Flight` (a subclass that interrupts in a phase). With ``probe``
    (a
    dict) every mock is asked for its end state before it is stopped (``probe`` gets them by
    vehicle id; ``before_probe()`` runs first). ``flight_kwargs``: more keywords for the
    flight (``signing``, ``gcs_urls``...); ``signing_keys``: K1 key file per vehicle id for the
    mocks (and the probe); ``lockstep``: the flight and the mocks hold for each other, as
    ``executor dry-run`` flies them (sitl_mock.lockstep); ``mock_speedup``: the mocks' own
    speed-up when it is not the flight's (without lockstep: vehicles slower or faster than
    the station). Returns (result, flight, log).
    """
    from executor.flight.flight import Flight, FlightOptions
    from executor.log.flightlog import read_flight_log

    opts = options or FlightOptions()
    opts.speedup = speedup
    fleet, _specs = start_mocks(plan, mock_speedup or speedup, tmp, extra=extra, homes=homes,
                                setpoint_logs=setpoint_logs, signing_keys=signing_keys,
                                lockstep=lockstep)
    opts.lockstep = fleet.lockstep_path  # as executor dry-run flies them
    try:
        flight = (flight_class or Flight)(plan, options=opts, log_path=tmp / "flight.mcap",
                                          **(flight_kwargs or {}))
        if setup is not None:
            setup(flight)
        result = flight.run()
        if probe is not None:
            if before_probe is not None:
                before_probe()
            probe.update(end_states(plan, signing_keys=signing_keys))
    finally:
        fleet.stop()
    return result, flight, read_flight_log(tmp / "flight.mcap")


def read_setpoint_log(path: Path, accepted_only: bool = True) -> np.ndarray:
    """Wall receive times (s) of the accepted (or, ``accepted_only=False``, of all received)
    setpoints in a mock's --setpoint-log."""
    rows = [line.split() for line in path.read_text().splitlines() if not line.startswith("#")]
    return np.array([float(r[0]) for r in rows
                     if len(r) >= 4 and (r[3] == "1" or not accepted_only)])


def fly_watched(plan: Plan, speedup: float, tmp: Path, bus_port: int, *,
                monitor_options=None, **kwargs):
    """:func:`fly_with_mocks` with the monitor ON (on a bus listening on loopback
    ``bus_port``) and every mock asked for its end state afterwards; returns (result, flight,
    log, monitor, end states). ``kwargs`` go to :func:`fly_with_mocks` (its ``setup`` gets
    (flight, monitor))."""
    from executor.bus.bus import Bus
    from executor.monitor.monitor import MonitorOptions, attach

    bus = Bus.open(plan.mission.name, listen=[f"tcp/127.0.0.1:{bus_port}"])
    monitors = []
    states: dict = {}
    user_setup = kwargs.pop("setup", None)
    # lost after 5 s of vehicle time (1 s wall at x5): a loaded shared machine must not make a
    # vehicle look lost
    mopts = monitor_options or MonitorOptions(prebuild=False, lost_timeout=5.0)

    def setup(flight) -> None:
        monitors.append(attach(flight, plan, bus, mopts))
        if user_setup is not None:
            user_setup(flight, monitors[0])

    try:
        result, flight, log = fly_with_mocks(plan, speedup, tmp, setup=setup, probe=states,
                                             **kwargs)
    finally:
        for m in monitors:
            m.close()
        bus.close()
    return result, flight, log, monitors[0], states
