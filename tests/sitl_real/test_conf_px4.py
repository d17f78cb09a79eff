"""The conformance bench's PX4 start-up parameters, its disturbance and the replans it reads
back (no real SITL needed): ``--px4-param`` reaches every instance before EKF2 starts, the
PX4 disturbance is a SIH drag step that is always restored, and every replan of a log is shown
with its method and its slack before the splice deadline."""

from __future__ import annotations

import math
import stat
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import conformance  # noqa: E402
import conformance_px4 as P  # noqa: E402

from executor.log.reader import FlightEvent  # noqa: E402
from planning.mission import load_mission  # noqa: E402


def test_params_parse_and_become_px4_start_up_variables():
    assert P.parse_params(["ekf2_rng_ctrl=2", "MPC_XY_P=0.5"]) == {"EKF2_RNG_CTRL": 2.0,
                                                                  "MPC_XY_P": 0.5}
    for bad in ("EKF2_HGT_REF", "=1", "EKF2_HGT_REF=baro"):
        with pytest.raises(ValueError, match="NAME=VALUE"):
            P.parse_params([bad])
    # an INT32 parameter is written as an integer, a float as itself
    assert P.px4_param_env({"EKF2_HGT_REF": 0.0, "MPC_XY_P": 0.95}) == {
        "PX4_PARAM_EKF2_HGT_REF": "0", "PX4_PARAM_MPC_XY_P": "0.95"}


def test_px4_instances_start_with_the_bench_configuration(tmp_path, monkeypatch):
    """Fleet.start gives every PX4 process the ``--px4-param`` parameters as PX4_PARAM_
    variables (rcS sets them before EKF2 starts), beside SIH's model and home."""
    build = tmp_path / "px4" / "build" / "px4_sitl_default"
    (build / "bin").mkdir(parents=True)
    (build / "etc").mkdir()
    fake = build / "bin" / "px4"
    fake.write_text("#!/bin/sh\nenv > env.txt\nsleep 30\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setattr(conformance, "wait_ready", lambda inst: None)
    mission = load_mission(conformance.REPO / "scenarios" / "wind_turbine.yaml")
    fleet = conformance.Fleet("px4", mission, tmp_path / "out", tmp_path / "px4", None, [],
                              P.parse_params(["EKF2_HGT_REF=0", "SENS_BAR_AUTOCAL=0"]))
    fleet.start()
    try:
        envs = []
        for inst in fleet.instances:
            f = inst.workdir / "env.txt"
            deadline = time.monotonic() + 20
            while not (f.exists() and "PX4_SIM_MODEL" in f.read_text()):
                assert time.monotonic() < deadline, "the fake px4 never ran"
                time.sleep(0.05)
            envs.append(dict(line.split("=", 1) for line in f.read_text().splitlines()
                             if "=" in line))
    finally:
        fleet.stop()
    assert all(e["PX4_PARAM_EKF2_HGT_REF"] == "0" and e["PX4_PARAM_SENS_BAR_AUTOCAL"] == "0"
               and e["PX4_SIM_MODEL"] == "sihsim_quadx"
               for e in envs)
    assert len({e["PX4_HOME_LAT"] + e["PX4_HOME_LON"] for e in envs}) == 3


def test_px4_disturbance_steps_sih_drag_and_restores_it():
    calls: list[tuple[str, float]] = []

    def set_param(name: str, value: float) -> float:
        calls.append((name, value))
        return 1.0

    d = P.Disturbance("uav3", "px4", set_param)
    for mt in np.arange(0.0, 12.0, 0.05):
        d(float(mt))
    assert calls == [("SIH_KDV", P.KDV_STEP), ("SIH_KDV", 1.0)]
    start, end = d.window()
    assert start == pytest.approx(P.DISTURB_AT, abs=0.06)
    assert end - start == pytest.approx(P.KDV_SECONDS, abs=0.06)
    assert "SIH_KDV 1.0 → 15 at t = 6.0 s" in d.describe() and "after its time" in d.describe()
    d.restore()  # once restored, never again
    assert len(calls) == 2


def test_px4_disturbance_ends_at_the_first_replan_of_its_vehicle():
    """The drag step lasts until the executor reports the disturbed vehicle's replan (the
    replan is flown in still air), a line wrapped in the output included."""
    calls: list[tuple[str, float]] = []
    d = P.Disturbance("uav3", "px4", lambda n, v: calls.append((n, v)) or 1.0)
    d.output("[ 1.0] uav3: replan (deviation 1.2 m > η = 1.00 m)")  # before the step: nothing
    d(6.0)
    d(6.5)
    d.output("[ 12.1] uav2: replan (deviation 1.04 m > η = 1.00 m): rejoined")
    assert calls == [("SIH_KDV", P.KDV_STEP)]
    d(7.3)
    d.output("[ 13.4] uav3: replan (deviation 1.09 m > η = 1.00 m): rejoined")
    assert calls == [("SIH_KDV", P.KDV_STEP), ("SIH_KDV", 1.0)]
    assert d.window() == (6.0, 7.3) and "at its replan" in d.describe()
    d(9.5)
    d.restore()
    assert len(calls) == 2


def test_px4_disturbance_is_restored_when_the_flight_ends_inside_it():
    calls: list[tuple[str, float]] = []
    d = P.Disturbance("uav3", "px4", lambda n, v: calls.append((n, v)) or 1.3)
    d(6.2)
    d(7.0)  # the executor exited here
    d.restore()
    assert calls == [("SIH_KDV", P.KDV_STEP), ("SIH_KDV", 1.3)]
    assert math.isnan(d.window()[1]) and "restored after the flight" in d.describe()
    untouched = P.Disturbance("uav3", "px4", lambda n, v: calls.append((n, v)))
    untouched(3.0)
    untouched.restore()  # never applied: nothing to put back
    assert len(calls) == 2 and "not disturbed" in untouched.describe()


def test_ardupilot_disturbance_is_one_shove():
    calls: list[tuple[str, float]] = []
    d = P.Disturbance("uav3", "ardupilot", lambda n, v: calls.append((n, v)))
    for mt in (5.9, 6.0, 6.5, 9.5, 12.0):
        d(mt)
    d.restore()
    assert calls == [("SIM_SHOVE_TIME", 600), ("SIM_SHOVE_X", 10.0)]


def _event(t: float, kind: str, vehicle: str, **fields) -> FlightEvent:
    return FlightEvent(t, kind, "info", vehicle, kind, fields)


def test_replans_are_read_with_method_and_lateness():
    log = SimpleNamespace(events=[
        _event(6.6, "splice", "uav3", slip=0.0),
        _event(6.6, "replan", "uav3", t_trigger=6.55, result="rejoined", method="min_jerk",
               latency=0.008, deadline_slack=0.38),
        _event(8.0, "replan", "uav3", t_trigger=7.9, result="rejoined", method="optimised",
               latency=0.6, deadline_slack=-0.05),
        _event(9.0, "replan", "uav2", t_trigger=8.9, result="late", latency=1.2),
    ])
    log.events_of = lambda kind, vehicle=None: [e for e in log.events if e.kind == kind]
    recs = P.replans_of(log)
    assert [(r.vehicle, r.method, r.late) for r in recs] == [
        ("uav3", "min_jerk", False), ("uav3", "optimised", True), ("uav2", "late", True)]
    assert recs[0].t == 6.55 and recs[0].slack == 0.38
    assert P.describe_replans(recs) == "3 (late×1,min_jerk×1,optimised×1; slack ≥ -0.05 s; 2 late)"
    assert P.describe_replans([]) == "0"
    slipped = SimpleNamespace(events=[_event(6.6, "splice", "uav3", slip=0.1),
                                      _event(6.6, "replan", "uav3", result="rejoined",
                                             method="min_jerk", deadline_slack=0.2)])
    slipped.events_of = lambda kind, vehicle=None: [e for e in slipped.events if e.kind == kind]
    assert P.replans_of(slipped)[0].late


def test_deviation_after_the_step_is_measured_against_the_setpoints():
    t = np.arange(0.0, 10.0, 0.05)
    sp = np.column_stack([t, np.zeros_like(t), np.ones_like(t)])
    pos = sp.copy()
    pos[(t >= 6.0) & (t < 8.0), 0] -= 1.4  # fell 1.4 m behind for 2 s
    v = SimpleNamespace(t=t, position=pos, setpoint_t=t, setpoint_p=sp)
    log = SimpleNamespace(vehicles={"uav3": v})
    assert P.deviation_after(log, "uav3", 6.0) == pytest.approx(1.4)
    assert P.deviation_after(log, "uav3", 8.5) == pytest.approx(0.0)
    assert P.deviation_after(log, "uav1", 6.0) is None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))


def test_the_px4_mission_copy_can_hover_higher(tmp_path):
    """``--px4-start-z``: every vehicle's first and last hover at that height (home boxes,
    urls and the rest as the mission has them)."""
    import yaml

    base = conformance.REPO / "scenarios" / "wind_turbine.yaml"
    urls = {"uav1": ("udpin://127.0.0.1:1", 1), "uav2": ("udpin://127.0.0.1:2", 2),
            "uav3": ("udpin://127.0.0.1:3", 3)}
    copy = yaml.safe_load(conformance.flavour_mission(base, "px4", urls, tmp_path, 1.5)
                          .read_text())
    shipped = yaml.safe_load(base.read_text())
    for v, s in zip(copy["vehicles"], shipped["vehicles"], strict=True):
        assert v["start"] == [s["start"][0], s["start"][1], 1.5] and v["home"] == s["home"]
        assert v["url"] == urls[v["id"]][0] and v["autopilot"] == "px4"
    load_mission(tmp_path / "mission-px4.yaml")  # still a valid mission
    same = yaml.safe_load(conformance.flavour_mission(base, "px4", urls, tmp_path).read_text())
    assert [v["start"] for v in same["vehicles"]] == [s["start"] for s in shipped["vehicles"]]
