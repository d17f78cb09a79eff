"""Separated landings, the geometry (executor.flight.landing): drift in the autopilots' holds,
landing sites kept Γ_dis apart, moves clear of the others, no descent onto a vehicle."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from executor.flight.landing import (
    HOLD_DRIFT,
    OFFBOARD_BRAKE,
    SeparationMeter,
    choose_holds,
    column_blocker,
    hold_drift,
    plan_landing,
    point_segment_distance,
)

SEP = 1.0
WS = (np.array([-4.0, -3.5, 0.0]), np.array([4.0, 3.5, 6.0]))


def _check_plan(plan, positions, sep=SEP, margin=0.2):
    """Sites pairwise ≥ Γ + margin apart (horizontal: their columns); each move's way keeps
    Γ + margin from the others where they are when it flies (moves one at a time)."""
    sites = plan.sites
    for a, b in itertools.combinations(sites, 2):
        d = np.hypot(*(sites[a].point[:2] - sites[b].point[:2]))
        assert d >= sep + margin - 1e-9, (a, b, d)
    where = {v: np.asarray(p, float) for v, p in positions.items()}
    for vid in plan.moves:
        s = sites[vid]
        for other, q in where.items():
            if other != vid:  # its column: it may be descending meanwhile
                col = np.array([q[0], q[1], 0.0])
                now = point_segment_distance(where[vid], col, q)  # closer already: opens up
                way = np.linspace(where[vid], s.via, 200)
                least = min(point_segment_distance(w, col, q) for w in way)
                assert least >= min(sep + margin, now) - 0.03, (vid, other, least, now)
        where[vid] = s.via


def test_brake_drifts_about_a_metre_and_loiter_much_less() -> None:
    ap = HOLD_DRIFT["ardupilot"].distance(0.9)
    px4 = HOLD_DRIFT["px4"].distance(0.9)
    assert 0.9 <= ap <= 1.2, ap
    assert px4 < 0.5 * ap, (px4, ap)
    assert OFFBOARD_BRAKE.distance(0.9) < px4
    path = HOLD_DRIFT["ardupilot"].path(np.zeros(3), np.array([0.9, 0.0, 0.0]),
                                        np.arange(0.0, 3.0, 0.05))
    assert path[-1][0] == pytest.approx(ap, abs=1e-6)  # at rest at the stopping distance
    assert np.all(np.diff(path[:, 0]) >= -1e-12)  # never backwards
    assert hold_drift("unknown") == HOLD_DRIFT["ardupilot"]  # the longer drift if unknown


def test_a_brake_that_would_close_the_gap_brakes_under_offboard_instead() -> None:
    """uav1 flies at 0.9 m/s towards uav2, 1.5 m away: BRAKE would carry it to ~0.45 m."""
    pos = {"uav1": np.array([0.0, 0.0, 2.0]), "uav2": np.array([1.5, 0.0, 2.0])}
    vel = {"uav1": np.array([0.9, 0.0, 0.0]), "uav2": np.zeros(3)}
    models = {v: HOLD_DRIFT["ardupilot"] for v in pos}
    assert choose_holds(pos, vel, models, SEP) == {"uav1": False, "uav2": True}
    # flying away from each other: both may use BRAKE
    vel["uav1"] = np.array([-0.9, 0.0, 0.0])
    assert choose_holds(pos, vel, models, SEP) == {"uav1": True, "uav2": True}


def test_vehicles_far_apart_keep_their_autopilots_hold() -> None:
    pos = {"a": np.array([-1.2, 2.2, 1.0]), "b": np.array([1.2, 2.2, 1.0]),
           "c": np.array([0.0, -2.0, 1.0])}
    vel = {v: np.array([0.5, 0.0, 0.0]) for v in pos}
    models = {v: HOLD_DRIFT["px4"] for v in pos}
    assert all(choose_holds(pos, vel, models, SEP).values())


def test_the_issue_case_lands_apart() -> None:
    """Interrupted at t = 4.03 s: uav1 at (0.54, 1.26, 3.09), uav2 at (1.34, 1.19, 1.43) —
    0.80 m apart horizontally: straight down they end 0.8 m apart (they ended 0.22 m apart)."""
    pos = {"uav1": np.array([0.54, 1.26, 3.09]), "uav2": np.array([1.34, 1.19, 1.43]),
           "uav3": np.array([0.0, -2.0, 1.0])}
    homes = {"uav1": (np.array([-1.8, 1.6, 0.0]), np.array([-0.6, 2.8, 2.0])),
             "uav2": (np.array([0.6, 1.6, 0.0]), np.array([1.8, 2.8, 2.0])),
             "uav3": (np.array([-0.6, -2.6, 0.0]), np.array([0.6, -1.4, 2.0]))}
    plan = plan_landing(pos, {v: 0.0 for v in pos}, SEP, homes=homes, workspace=WS)
    assert not plan.refused
    assert plan.sites["uav3"].how == "straight down"
    assert len(plan.moves) == 1
    _check_plan(plan, pos)


def test_a_vertical_stack_is_taken_apart() -> None:
    pos = {"low": np.array([0.0, 0.0, 1.0]), "high": np.array([0.0, 0.0, 3.0])}
    plan = plan_landing(pos, {"low": 0.0, "high": 0.0}, SEP, workspace=WS)
    assert not plan.refused and len(plan.moves) == 1
    _check_plan(plan, pos)
    mover = plan.moves[0]
    assert plan.sites[mover].how == "nearest clear point"
    # the nearest: just beyond Γ + margin
    assert np.hypot(*(plan.sites[mover].point[:2] - pos[mover][:2])) <= SEP + 0.2 + 0.25 + 1e-9


def test_home_box_is_preferred_when_clear_and_obstacles_are_avoided() -> None:
    tower = (np.array([-0.25, -0.25, 0.0]), np.array([0.25, 0.25, 3.0]))
    pos = {"a": np.array([0.0, 0.0, 3.5]), "b": np.array([2.5, 0.0, 1.0])}
    homes = {"a": (np.array([-2.6, -0.6, 0.0]), np.array([-1.4, 0.6, 2.0]))}
    plan = plan_landing(pos, {"a": 0.0, "b": 0.0}, SEP, homes=homes, workspace=WS,
                        obstacles=[tower])
    assert plan.sites["a"].how == "home box", plan.describe("a")  # not onto the tower
    assert plan.sites["a"].point[:2] == pytest.approx([-2.0, 0.0])
    assert plan.sites["b"].how == "straight down"


def test_an_obstacle_above_does_not_stop_a_landing_straight_down() -> None:
    blade = (np.array([-0.05, -1.05, 1.6]), np.array([0.05, -0.65, 3.0]))
    pos = {"a": np.array([0.0, -1.2, 0.9])}  # under the blade's tip
    plan = plan_landing(pos, {"a": 0.0}, SEP, workspace=WS, obstacles=[blade])
    assert plan.sites["a"].how == "straight down"
    pos = {"a": np.array([0.0, -1.2, 3.4])}  # above it: not down onto it
    plan = plan_landing(pos, {"a": 0.0}, SEP, workspace=WS, obstacles=[blade])
    assert plan.sites["a"].move


def test_no_clear_site_is_refused_and_said() -> None:
    ws = (np.array([-0.6, -0.6, 0.0]), np.array([0.6, 0.6, 3.0]))  # room for one only
    pos = {"a": np.array([0.0, 0.0, 1.0]), "b": np.array([0.2, 0.0, 2.5])}
    plan = plan_landing(pos, {"a": 0.0, "b": 0.0}, SEP, workspace=ws)
    assert list(plan.refused) == ["b"]  # the lower one lands straight down, away from b
    assert plan.sites["a"].how == "straight down"
    assert "holding" in plan.describe("b") and "a's landing site" in plan.refused["b"]


def test_fixed_vehicles_are_kept_clear_of() -> None:
    """A vehicle already on the ground below: the one above does not come down onto it."""
    pos = {"a": np.array([0.0, 0.0, 2.0])}
    plan = plan_landing(pos, {"a": 0.0}, SEP, workspace=WS, fixed=[np.array([0.3, 0.0, 0.0])])
    assert plan.sites["a"].move
    assert np.hypot(*(plan.sites["a"].point[:2] - [0.3, 0.0])) >= SEP + 0.2


@pytest.mark.parametrize("seed", range(20))
def test_random_fleets_land_apart(seed) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    pos = {f"u{i}": np.array([rng.uniform(-3, 3), rng.uniform(-2.5, 2.5), rng.uniform(0.5, 4)])
           for i in range(n)}
    plan = plan_landing(pos, {v: 0.0 for v in pos}, SEP, workspace=WS)
    assert set(plan.sites) | set(plan.refused) == set(pos)
    _check_plan(plan, pos)
    assert len(plan.refused) == 0  # room enough in 8 x 7 m for six


def test_column_blocker_and_the_meter() -> None:
    others = {"b": np.array([0.5, 0.0, 0.0]), "c": np.array([3.0, 0.0, 0.0])}
    assert column_blocker("a", np.array([0.0, 0.0, 2.0]), others, SEP) == ("b", 0.5)
    assert column_blocker("a", np.array([-2.0, 0.0, 2.0]), others, SEP) is None
    # one above it does not stop it descending (it goes away from it)
    assert column_blocker("a", np.array([0.0, 0.0, 1.0]), {"b": np.array([0.5, 0.0, 2.5])},
                          SEP) is None
    m = SeparationMeter()
    m.add(1.0, {"a": np.array([0.0, 0.0, 0.0]), "b": np.array([2.0, 0.0, 0.0]), "c": None})
    m.add(2.0, {"a": np.array([0.0, 0.0, 0.0]), "b": np.array([1.5, 0.0, 0.0])})
    (pair, d, t) = m.minimum()
    assert pair == ("a", "b") and d == pytest.approx(1.5) and t == 2.0
    assert m.as_fields() == [{"a": "a", "b": "b", "min_m": 1.5, "t": 2.0}]
