"""The conformance bench restarts the instances and flies again when a preflight refuses a
vehicle that stands off its home box (a landing that drifted after its home-hold window made
every later flight of a run refuse: 5 of 10 PX4 flights lost), and keeps PX4's ULogs."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import conformance  # noqa: E402


def test_a_preflight_refusal_off_home_asks_for_a_restart(tmp_path):
    out = tmp_path / "f.out"
    out.write_text("✗ uav1: 0.78 m outside its home box (horizontal footprint ...)\n"
                   "FAILED (preflight); log: f.mcap\n")
    assert conformance.refused_off_home(conformance.Run("flight 6", 2, 3.0), out)
    flown = conformance.Run("flight 6", 0, 50.0, report={"verdict": "SATISFIED"})
    assert not conformance.refused_off_home(flown, out)
    other = tmp_path / "g.out"
    other.write_text("✗ uav1: estimator not healthy\n")
    assert not conformance.refused_off_home(conformance.Run("flight 6", 2, 3.0), other)


def test_px4_ulogs_survive_a_restart(tmp_path):
    inst = conformance.Instance("uav2", "px4", 1, 2, "u", "s", tmp_path / "instance_1")
    (inst.workdir / "log" / "2026-12-20").mkdir(parents=True)
    (inst.workdir / "log" / "2026-12-20" / "21_00_00.ulg").write_bytes(b"ULog")
    conformance.keep_logs(inst, tmp_path / "ulogs" / "start1")
    assert (tmp_path / "ulogs" / "start1" / "uav2" / "2026-12-20" / "21_00_00.ulg").exists()
    assert not (inst.workdir / "log").exists()


def test_a_simulated_sensor_that_stopped_asks_for_a_restart_other_refusals_stand(tmp_path):
    out = tmp_path / "f.out"
    out.write_text("[    1.02] uav1: Preflight Fail: No valid data from Compass 0\n"
                   "✗ uav1: estimator not healthy (ESTIMATOR_STATUS: ...)\n"
                   "FAILED (preflight); log: f.mcap\n")
    refused = conformance.Run("flight 7", 2, 3.0)
    assert conformance.simulated_sensor_lost(refused, out) == \
        "uav1: Preflight Fail: No valid data from Compass 0"
    flown = conformance.Run("flight 7", 0, 50.0, report={"verdict": "SATISFIED"})
    assert conformance.simulated_sensor_lost(flown, out) is None
    other = tmp_path / "g.out"
    other.write_text("✗ uav1: estimator not healthy (ESTIMATOR_CONST_POS_MODE set)\n"
                     "FAILED (preflight); log: g.mcap\n")
    assert conformance.simulated_sensor_lost(refused, other) is None
