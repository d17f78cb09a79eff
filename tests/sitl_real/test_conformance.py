"""Opt-in: the conformance bench against real PX4 SIH SITL and ArduCopter SITL (``-m sitl``).

Given the builds by environment variables, ``STLFLEET_PX4_DIR`` (a built PX4 tree) and/or
``STLFLEET_ARDUPILOT_BIN`` (a built ``arducopter``), in a loopback-only network namespace::

    STLFLEET_PX4_DIR=~/PX4-Autopilot ip netns exec sitl python -m pytest -m sitl tests/sitl_real

``STLFLEET_SITL_FLIGHTS`` sets the normal flights per flavour (default 3). Skipped, saying
why, when no build is given; CI gives none.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import conformance  # noqa: E402

PX4 = os.environ.get("STLFLEET_PX4_DIR")
ARDUPILOT = os.environ.get("STLFLEET_ARDUPILOT_BIN")
FLIGHTS = int(os.environ.get("STLFLEET_SITL_FLIGHTS", "3"))

pytestmark = pytest.mark.sitl


def _args(tmp: Path, **kw: str | None) -> argparse.Namespace:
    return argparse.Namespace(
        mission=str(conformance.REPO / "scenarios" / "wind_turbine.yaml"), flights=FLIGHTS,
        skip=[], ardupilot_defaults=None, px4=kw.get("px4"), ardupilot=kw.get("ardupilot"))


def _check(summary: dict) -> None:
    runs = {r["kind"]: r for r in summary["runs"]}
    assert summary["satisfied"] >= 0.9 * summary["flights"], summary
    assert summary["heading_median_deg_max"] <= 5.0 and summary["heading_max_deg_max"] <= 20.0
    assert summary["all_end_states_safe"], summary
    assert runs["ctrl-c 4 s"]["exit"] == 130
    assert all(e == "disarmed/on_ground" for e in runs["ctrl-c 4 s"]["ends"].values())
    assert runs["disturbance"]["replans"] >= 1 and runs["disturbance"]["late"] == 0, runs
    assert runs["fence"]["note"].startswith("fence read back = workspace")
    assert runs["gate"]["exit"] == 2 and runs["gate"]["note"].startswith("refused naming")


def _need(what: str | None, var: str) -> None:
    if not what:
        pytest.skip(f"no real SITL build given: set {var} to fly against it")
    if not conformance.loopback_only():
        pytest.skip("not in a loopback-only network namespace (ip netns exec …)")


def test_px4_sih_conformance(tmp_path: Path) -> None:
    _need(PX4, "STLFLEET_PX4_DIR")
    _check(conformance.run_flavour("px4", _args(tmp_path, px4=PX4), tmp_path))


def test_arducopter_conformance(tmp_path: Path) -> None:
    _need(ARDUPILOT, "STLFLEET_ARDUPILOT_BIN")
    _check(conformance.run_flavour("ardupilot", _args(tmp_path, ardupilot=ARDUPILOT), tmp_path))
