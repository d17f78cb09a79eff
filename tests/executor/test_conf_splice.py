"""A replan result back a few ticks after its splice time (the replanner starved of CPU, as
measured on real PX4 SITL under load: 0.05–0.10 s past its deadline) is flown from the next
tick, its slip recorded; one further behind is refused as before."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from executor.flight.mission import SPLICE_SLIP, MissionPhase
from executor.flight.streamer import ROW, Segment
from planning.trajectory import VehicleTrajectory
from vehicles.frames import Geodetic, LocalFrame

TS = 0.05


class _Streamer:
    def __init__(self, j: int) -> None:
        self.j, self.mission_start, self.segments = j, 0, {}

    def next_tick(self) -> int:
        return self.j + 1

    def set_segment(self, vid: str, seg: Segment | None) -> None:
        self.segments[vid] = seg


def _phase(now_tick: int) -> tuple[MissionPhase, list[tuple[str, dict]]]:
    events: list[tuple[str, dict]] = []
    here = Geodetic(50.0764, 14.418, 250.0)
    frame = LocalFrame.between(here, here)
    f = SimpleNamespace(
        streamer=_Streamer(now_tick), ts=TS, aborting=False, controlled={"uav1"}, lost=set(),
        drivers={"uav1": SimpleNamespace(frame=frame)}, drag={},
        control=SimpleNamespace(get=lambda vid: SimpleNamespace(offboard=True, intent="mission",
                                                                reason="")),
        _event=lambda kind, text, **kw: events.append((text, kw)))
    phase = MissionPhase(f)  # type: ignore[arg-type]
    enu = np.zeros((400, ROW))
    phase.segments["uav1"] = Segment(0, enu, enu.copy(), "mission")
    return phase, events


def _away(t0: float) -> VehicleTrajectory:
    t = np.arange(int(round(t0 / TS)), 400) * TS
    n = len(t)
    p = np.tile([3.0, 0.0, 2.0], (n, 1))
    return VehicleTrajectory("uav1", t, p, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n))


def test_a_splice_in_time_starts_where_asked():
    phase, events = _phase(now_tick=100)  # next tick 101, first free tick 102
    assert phase.splice("uav1", _away(6.0), 6.0) == 120
    assert events[-1][1]["slip"] == 0
    assert "after its splice time" not in events[-1][0]


def test_a_splice_a_few_ticks_late_is_flown_from_the_next_tick():
    phase, events = _phase(now_tick=170)  # first free tick 172 = t 8.60
    k = phase.splice("uav1", _away(8.5), 8.5)
    assert k == 172
    text, fields = events[-1]
    assert fields["slip"] == pytest.approx(0.10)
    assert "0.10 s after its splice time t=8.50 s" in text
    seg = phase.segments["uav1"]
    assert np.all(seg.enu[:172, 0] == 0.0) and np.all(seg.enu[172:, 0] == 3.0)


def test_a_splice_further_behind_is_refused():
    phase, _ = _phase(now_tick=170)
    late = 172 * TS - SPLICE_SLIP - 2 * TS
    with pytest.raises(ValueError, match="in the past"):
        phase.splice("uav1", _away(late), late)
    # and max_slip 0 refuses any late one
    with pytest.raises(ValueError, match="in the past"):
        phase.splice("uav1", _away(8.5), 8.5, max_slip=0.0)
