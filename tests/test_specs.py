"""The wind-turbine formula (eq. 2, 3a–3f, 6) on hand-made trajectories.

Trajectories are piecewise constant ("teleporting" between held points): the spec does not care
about dynamics, and the held points make every robustness value computable by hand. The
geometry is a frozen copy of the first draft of ``scenarios/wind_turbine.yaml`` (the shipped
scenario is tuned independently); the shipped one is only checked structurally.
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np
import pytest
import yaml

from planning.mission import builtin_scenario, load_mission, mission_from_dict
from planning.specs import CATEGORIES, MissionSpec
from planning.stl.weighted import conjunction_scales

DRAFT_WIND_TURBINE = """
name: wind_turbine
description: >
  Compact mock-up of the paper's wind-turbine inspection: 3 drones, 9 pylon targets,
  1 blade (2 sides), T_N = 13 s, Ts = 0.05 s.
world:
  origin: {lat: 50.0764, lon: 14.4180, alt: 250.0}
  workspace: {min: [-4.0, -4.0, 0.0], max: [4.0, 6.0, 7.0]}
obstacles:
  - {id: tower, kind: tower, min: [-0.3, -0.3, 0.0], max: [0.3, 0.3, 3.6]}
  - {id: nacelle, kind: nacelle, min: [-0.4, -0.6, 3.6], max: [0.4, 0.6, 4.2]}
  - {id: blade, kind: blade, min: [-0.1, 0.6, 1.8], max: [0.1, 0.9, 3.9]}
targets:
  - {id: T1, min: [-1.5, -1.5, 0.8], max: [0.5, 0.5, 2.8], dwell: 1.0}
  - {id: T2, min: [-0.5, -1.5, 0.8], max: [1.5, 0.5, 2.8], dwell: 1.0}
  - {id: T3, min: [-1.5, -1.5, 2.0], max: [0.5, 0.5, 4.0], dwell: 1.0, requires: [zoom]}
  - {id: T4, min: [-0.5, -1.5, 2.0], max: [1.5, 0.5, 4.0], dwell: 1.0, requires: [zoom]}
  - {id: T5, min: [-1.5, -2.0, 3.2], max: [0.5, 0.0, 5.2], dwell: 1.0}
  - {id: T6, min: [-0.5, -2.0, 3.2], max: [1.5, 0.0, 5.2], dwell: 1.0}
  - {id: T7, min: [-2.5, -1.0, 3.2], max: [-0.5, 1.0, 5.2], dwell: 1.0, requires: [zoom]}
  - {id: T8, min: [0.5, -1.0, 3.2], max: [2.5, 1.0, 5.2], dwell: 1.0}
  - {id: T9, min: [-1.0, -0.8, 4.6], max: [1.0, 1.2, 6.6], dwell: 1.0}
blades:
  - id: B1
    standoff: 2.5
    margin: 1.0
    sweep_time: 1.5
    requires: [lidar]
    sides:
      - id: B1_east
        surface_point: [0.1, 0.75, 2.8]
        normal: [1.0, 0.0, 0.0]
        coverage: {min: [1.6, 0.0, 1.4], max: [3.4, 1.5, 4.3]}
        leading_edge: [2.6, 0.75, 1.9]
        rotor_shaft: [2.6, 0.75, 3.8]
      - id: B1_west
        surface_point: [-0.1, 0.75, 2.8]
        normal: [-1.0, 0.0, 0.0]
        coverage: {min: [-3.4, 0.0, 1.4], max: [-1.6, 1.5, 4.3]}
        leading_edge: [-2.6, 0.75, 1.9]
        rotor_shaft: [-2.6, 0.75, 3.8]
vehicles:
  - id: uav1
    url: udpin://127.0.0.1:14540
    autopilot: px4
    start: [-2.0, -3.0, 1.0]
    home: {min: [-2.6, -3.6, 0.0], max: [-1.4, -2.4, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits: {velocity: [2.0, 2.0, 2.0], acceleration: [5.0, 5.0, 5.0]}
    capabilities: [zoom]
  - id: uav2
    url: udpin://127.0.0.1:14541
    autopilot: px4
    start: [0.0, -3.0, 1.0]
    home: {min: [-0.6, -3.6, 0.0], max: [0.6, -2.4, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits: {velocity: [2.0, 2.0, 2.0], acceleration: [5.0, 5.0, 5.0]}
    capabilities: [zoom, lidar]
  - id: uav3
    url: udpin://127.0.0.1:14542
    autopilot: px4
    start: [2.0, -3.0, 1.0]
    home: {min: [1.4, -3.6, 0.0], max: [2.6, -2.4, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits: {velocity: [2.0, 2.0, 2.0], acceleration: [5.0, 5.0, 5.0]}
    capabilities: [lidar]
timing: {ts: 0.05, horizon: 13.0, home_hold: 1.0}
safety: {separation: 1.0, replan_threshold: 1.0}
planner: {smoothing: 10.0, margin: 0.2}
weights: {tr: 1.0, bla: 1.0, ws: 2.0, hm: 1.0, obs: 4.0, dis: 3.0}
"""
MISSION = mission_from_dict(yaml.safe_load(DRAFT_WIND_TURBINE), "draft wind_turbine")
K = MISSION.timing.steps + 1  # 261

HOME = {v.id: tuple(v.start) for v in MISSION.vehicles}
# slot boundaries in samples; the last slot (everyone home) covers the final T_hm
SLOTS = [(0, 20), (20, 55), (55, 90), (90, 125), (125, 170), (170, 215), (215, K)]
T = {
    "T1": (-1.0, -1.0, 1.8), "T2": (1.0, -1.0, 1.8), "T3": (-1.0, -1.0, 3.0),
    "T4": (1.0, -1.0, 3.0), "T5": (-1.0, -1.0, 4.2), "T6": (1.0, -1.0, 4.2),
    "T7": (-1.5, 0.0, 4.2), "T8": (1.5, 0.0, 4.2), "T9": (0.0, 0.2, 5.6),
    "east": (2.5, 0.75, 2.8), "west": (-2.5, 0.75, 2.8), "idle": (0.0, -2.5, 5.0),
}
ROUTES = {  # one held point per slot
    "uav1": ["home", "T1", "T3", "T5", "T7", "home", "home"],
    "uav2": ["home", "T4", "T6", "T9", "idle", "home", "home"],
    "uav3": ["home", "T2", "east", "T8", "west", "home", "home"],
}


def plan(routes=None, overrides=()) -> dict[str, np.ndarray]:
    """Positions from the routes; ``overrides`` = [(vehicle, first, last, point)] (inclusive)."""
    routes = routes or ROUTES
    out = {}
    for vid, route in routes.items():
        p = np.zeros((K, 3))
        for (a, b), name in zip(SLOTS, route, strict=True):
            p[a:b] = HOME[vid] if name == "home" else T[name]
        out[vid] = p
    for vid, first, last, point in overrides:
        out[vid][first : last + 1] = point
    return out


@pytest.fixture(scope="module")
def spec() -> MissionSpec:
    return MissionSpec.build(MISSION)


@pytest.fixture(scope="module")
def good(spec):
    return {r.name: r for r in spec.breakdown(plan())}


def test_names_cover_eq2(spec):
    assert spec.length == K
    assert spec.names == (
        [f"ws.uav{i}" for i in (1, 2, 3)] + [f"obs.uav{i}" for i in (1, 2, 3)]
        + ["dis.uav1.uav2", "dis.uav1.uav3", "dis.uav2.uav3"]
        + [f"tr.T{i}" for i in range(1, 10)] + ["bla.B1_east", "bla.B1_west"]
        + [f"hm.uav{i}" for i in (1, 2, 3)]
    )
    # the OR of eq. 3e/3f runs only over capable drones
    assert spec.subspec("tr.T3").vehicles == ("uav1", "uav2")
    assert spec.subspec("tr.T1").vehicles == ("uav1", "uav2", "uav3")
    assert spec.subspec("bla.B1_west").vehicles == ("uav2", "uav3")
    assert spec.subspec("bla.B1_west").task == "B1"


def test_hand_made_plan_satisfies_every_subspec_with_hand_margins(spec, good):
    expected = {
        "ws": 1.0,  # at home: 1 m above the ground, 1 m from the y = −4 wall
        "obs.uav1": 0.6,  # T5 point is 0.6 m left of the nacelle
        "dis.uav2.uav3": 0.2,  # 1.2 m apart at T4 / T2
        "tr.T1": 0.5, "tr.T7": 1.0, "tr.T9": 1.0,
        "bla.B1_east": 0.75, "bla.B1_west": 0.75,  # 0.75 m inside the coverage box in y
        "hm": 0.6,
    }
    for key, value in expected.items():
        names = [n for n in good if n == key or n.startswith(key + ".")]
        assert names
        for n in names:
            assert good[n].robustness == pytest.approx(value), n
    assert all(r.satisfied for r in good.values())
    assert spec.robustness(plan()) == pytest.approx(min(r.robustness for r in good.values()))
    assert spec.robustness(plan()) == pytest.approx(0.2)


def test_workspace_violation(spec, good):
    got = {r.name: r for r in spec.breakdown(plan(overrides=[("uav2", 130, 134, (0, -2.5, 7.4))]))}
    assert got["ws.uav2"].robustness == pytest.approx(-0.4)
    assert 130 <= got["ws.uav2"].worst_step <= 134
    assert got["ws.uav2"].worst_time == pytest.approx(got["ws.uav2"].worst_step * MISSION.ts)
    assert got["ws.uav1"].robustness == good["ws.uav1"].robustness
    assert spec.robustness(plan(overrides=[("uav2", 130, 134, (0, -2.5, 7.4))])) < 0


def test_obstacle_violation_inside_the_nacelle(spec, good):
    got = {r.name: r for r in spec.breakdown(plan(overrides=[("uav1", 140, 150, (0, 0, 3.9))]))}
    assert got["obs.uav1"].robustness == pytest.approx(-0.3)  # 0.3 m deep from the top/bottom
    assert 140 <= got["obs.uav1"].worst_step <= 150
    assert got["obs.uav2"].robustness == good["obs.uav2"].robustness


def test_separation_violation(spec, good):
    got = {r.name: r for r in spec.breakdown(plan(overrides=[("uav3", 90, 94, (0, 0.2, 5.0))]))}
    assert got["dis.uav2.uav3"].robustness == pytest.approx(0.6 - 1.0)
    assert 90 <= got["dis.uav2.uav3"].worst_step <= 94
    assert got["dis.uav1.uav2"].robustness == good["dis.uav1.uav2"].robustness
    assert got["tr.T8"].satisfied  # uav3 still holds T8 for 30 samples


def test_target_never_visited(spec):
    routes = dict(ROUTES, uav2=["home", "T4", "T6", "idle", "idle", "home", "home"])
    got = {r.name: r for r in spec.breakdown(plan(routes))}
    # best approach to T9 = [−1,−0.8,4.6]..[1,1.2,6.6]: T5/T6 points, 0.2 m short in y, 0.4 in z
    assert got["tr.T9"].robustness == pytest.approx(-0.4)
    assert got["tr.T6"].robustness == pytest.approx(0.5)


def test_target_visited_shorter_than_its_dwell(spec):
    routes = dict(ROUTES, uav2=["home", "T4", "T6", "idle", "idle", "home", "home"])
    short = plan(routes, overrides=[("uav2", 95, 109, T["T9"])])  # 15 samples < 21
    assert spec.breakdown(short)[spec.names.index("tr.T9")].robustness == pytest.approx(-0.4)
    enough = plan(routes, overrides=[("uav2", 95, 115, T["T9"])])  # 21 samples = 1 s
    assert spec.breakdown(enough)[spec.names.index("tr.T9")].robustness == pytest.approx(1.0)


def test_blade_side_swept_by_an_incapable_drone_does_not_count(spec):
    routes = {
        "uav1": ["home", "T1", "T3", "T5", "west", "home", "home"],  # uav1 has no lidar
        "uav2": ["home", "T4", "T6", "T9", "T7", "home", "home"],
        "uav3": ["home", "T2", "east", "T8", "home", "home", "home"],
    }
    got = {r.name: r for r in spec.breakdown(plan(routes))}
    # uav1's perfect sweep is ignored; the best capable approach is uav2 at T7 (−1.5, 0, 4.2),
    # 0.1 m short of the coverage box (x <= −1.6) and of the band (dist >= 1.5)
    assert got["bla.B1_west"].robustness == pytest.approx(-0.1)
    assert got["bla.B1_west"].vehicle == "uav2"
    assert got["bla.B1_east"].robustness == pytest.approx(0.75)
    assert got["tr.T7"].robustness == pytest.approx(1.0)  # uav2 (zoom) took T7


def test_blade_sweep_outside_the_standoff_band():
    # with ε = 0.5 the east band is dist = x − 0.1 ∈ (2.0, 3.0); x = 3.3 is inside the coverage
    # box (x <= 3.4) but 0.2 m beyond the band
    blade = MISSION.blades[0].model_copy(update={"margin": 0.5})
    narrow = MissionSpec.build(MISSION.model_copy(update={"blades": (blade,)}), tasks=["B1"])
    assert narrow.names[-5:-3] == ["bla.B1_east", "bla.B1_west"]
    moved = plan(overrides=[("uav3", 55, 89, (3.3, 0.75, 2.8))])
    assert narrow.robustness_by_spec(moved)["bla.B1_east"] == pytest.approx(-0.2)
    wide = MissionSpec.build(MISSION, tasks=["B1"])
    assert wide.robustness_by_spec(moved)["bla.B1_east"] == pytest.approx(0.1)  # coverage binds


def test_not_home_at_the_end(spec, good):
    got = {r.name: r for r in spec.breakdown(plan(overrides=[("uav3", 250, K - 1, (2, -2, 1))]))}
    assert got["hm.uav3"].robustness == pytest.approx(-0.4)  # home box y <= −2.4
    assert got["hm.uav3"].worst_step >= 250
    # home only matters in the final T_hm = 1 s: leaving earlier is fine
    early = {r.name: r for r in spec.breakdown(plan(overrides=[("uav3", 200, 230, (2, -2, 1))]))}
    assert early["hm.uav3"].robustness == good["hm.uav3"].robustness


def test_weighted_eq6(spec, good):
    categories = [c for c in CATEGORIES if any(r.category == c for r in good.values())]
    per_category = [min(r.robustness for r in good.values() if r.category == c)
                    for c in categories]
    weights = [getattr(MISSION.weights, c) for c in categories]
    pos, _ = conjunction_scales(weights)
    expected = min(p * r for p, r in zip(pos, per_category, strict=True))
    assert spec.weighted_robustness(plan()) == pytest.approx(expected)
    assert spec.weighted_robustness(plan()) != pytest.approx(spec.robustness(plan()))
    equal = MissionSpec.build(MISSION.model_copy(update={"weights": None}))
    assert equal.weighted_robustness(plan()) == pytest.approx(spec.robustness(plan()))
    bad = plan(overrides=[("uav1", 140, 150, (0, 0, 3.9))])
    assert spec.weighted_robustness(bad) < 0
    assert np.isfinite(spec.weighted_smooth_robustness(bad))


def test_smooth_numpy_and_casadi_agree_and_stay_below_exact(spec):
    positions = plan()
    smooth = spec.smooth_robustness(positions)
    assert smooth <= spec.robustness(positions)
    syms = {v: ca.SX.sym(v, K, 3) for v in spec.vehicles}
    expr = spec.smooth_robustness(syms)
    fn = ca.Function("rho", [syms[v] for v in spec.vehicles], [expr])
    assert float(fn(*[positions[v] for v in spec.vehicles])) == pytest.approx(smooth, abs=1e-10)
    gap = spec.approximation_gap(positions)
    assert gap == pytest.approx(spec.robustness(positions) - smooth) and gap >= 0
    by_spec = spec.smooth_by_spec(positions)
    exact = spec.robustness_by_spec(positions)
    assert set(by_spec) == set(spec.names)
    assert all(by_spec[n] <= exact[n] + 1e-12 for n in spec.names)
    assert spec.smooth_robustness(positions, smoothing=1000.0) == pytest.approx(
        spec.robustness(positions), abs=0.01)
    # shared-sum windows underflow at λ = 1000 (spread ≈ 6 m ≫ 700/λ) but stay sound
    shared = spec.smooth_robustness(positions, smoothing=1000.0, stable_windows=False)
    assert np.isfinite(shared) and shared <= spec.robustness(positions)


def test_replanning_one_drone_against_fixed_trajectories(spec):
    full = plan()
    fixed = {"uav1": full["uav1"], "uav3": full["uav3"]}
    one = MissionSpec.build(MISSION, vehicles=["uav2"], fixed_positions=fixed)
    assert one.names[:4] == ["ws.uav2", "obs.uav2", "dis.uav2.uav1", "dis.uav2.uav3"]
    assert "dis.uav1.uav3" not in one.names
    mine = one.robustness_by_spec({"uav2": full["uav2"]})
    everyone = spec.robustness_by_spec(full)
    assert mine["dis.uav2.uav1"] == pytest.approx(everyone["dis.uav1.uav2"])
    assert mine["dis.uav2.uav3"] == pytest.approx(everyone["dis.uav2.uav3"])
    # T2 is done by the fixed uav3 in the full plan; uav2 alone never visits it
    assert mine["tr.T2"] < 0 < everyone["tr.T2"]


def test_fixed_drones_can_be_symbolic_parameters():
    full = plan()
    one = MissionSpec.build(MISSION, vehicles=["uav2"],
                            fixed_positions={"uav1": np.zeros((K, 3)), "uav3": np.zeros((K, 3))})
    syms = {v: ca.SX.sym(v, K, 3) for v in ("uav1", "uav2", "uav3")}
    expr = one.smooth_robustness(syms)
    fn = ca.Function("rho", [syms["uav1"], syms["uav2"], syms["uav3"]], [expr])
    got = float(fn(full["uav1"], full["uav2"], full["uav3"]))
    real = MissionSpec.build(MISSION, vehicles=["uav2"],
                             fixed_positions={"uav1": full["uav1"], "uav3": full["uav3"]})
    assert got == pytest.approx(real.smooth_robustness({"uav2": full["uav2"]}), abs=1e-10)
    dis = one.smooth_by_spec(syms)["dis.uav2.uav3"]
    dis_fn = ca.Function("dis", [syms["uav1"], syms["uav2"], syms["uav3"]], [dis])
    with_params = float(dis_fn(full["uav1"], full["uav2"], full["uav3"]))
    assert with_params == pytest.approx(
        real.smooth_by_spec({"uav2": full["uav2"]})["dis.uav2.uav3"], abs=1e-10)
    # with the dummies (uav3 parked at the origin) the value would differ
    assert with_params != pytest.approx(
        one.smooth_by_spec({"uav2": full["uav2"]})["dis.uav2.uav3"], abs=1e-3)


def test_restricted_window_and_tasks(spec):
    full = plan()
    start, horizon = 60, 5.0  # t = 3 s .. 8 s
    fixed = {"uav1": full["uav1"], "uav3": full["uav3"]}
    window = MissionSpec.build(MISSION, vehicles=["uav2"], tasks=["T9"], horizon=horizon,
                               fixed_positions=fixed, start_step=start, home=False)
    assert window.length == 101
    assert [n for n in window.names if n.startswith(("tr", "bla", "hm"))] == ["tr.T9"]
    got = {r.name: r for r in window.breakdown({"uav2": full["uav2"][start : start + 101]})}
    assert got["tr.T9"].robustness == pytest.approx(1.0)
    gap = np.linalg.norm(full["uav2"] - full["uav3"], axis=1)[start : start + 101]
    assert got["dis.uav2.uav3"].robustness == pytest.approx(gap.min() - 1.0)
    assert got["dis.uav2.uav3"].robustness == pytest.approx(np.sqrt(2.25 + 0.04 + 1.96) - 1.0)
    assert got["dis.uav2.uav3"].worst_time == pytest.approx((start + 30) * MISSION.ts)  # T9/T8


def test_bad_scopes_are_rejected():
    with pytest.raises(ValueError, match="no drone"):
        MissionSpec.build(MISSION, vehicles=["uav3"], tasks=["T3"])  # T3 needs zoom
    with pytest.raises(ValueError, match="unknown task"):
        MissionSpec.build(MISSION, tasks=["T99"])
    with pytest.raises(ValueError, match="unknown vehicle"):
        MissionSpec.build(MISSION, vehicles=["uav9"])
    with pytest.raises(ValueError, match="both planned and fixed"):
        MissionSpec.build(MISSION, vehicles=["uav1"], fixed_positions={"uav1": np.zeros((K, 3))})
    spec = MissionSpec.build(MISSION)
    with pytest.raises(ValueError, match="samples"):
        spec.robustness({v: np.zeros((K - 1, 3)) for v in spec.vehicles})
    with pytest.raises(KeyError, match="uav3"):
        spec.robustness({"uav1": np.zeros((K, 3)), "uav2": np.zeros((K, 3))})


def test_shipped_scenario_builds_the_full_formula():
    mission = load_mission(builtin_scenario("wind_turbine"))
    spec = MissionSpec.build(mission)
    drones = mission.vehicle_ids
    sides = [s.id for b in mission.blades for s in b.sides]
    assert spec.names == (
        [f"ws.{d}" for d in drones]
        + ([f"obs.{d}" for d in drones] if mission.obstacles else [])
        + [f"dis.{a}.{b}" for a, b in itertools.combinations(drones, 2)]
        + [f"tr.{t.id}" for t in mission.targets]
        + [f"bla.{s}" for s in sides]
        + [f"hm.{d}" for d in drones]
    )
    starts = {v.id: np.tile(v.start, (spec.length, 1)) for v in mission.vehicles}
    got = {r.name: r for r in spec.breakdown(starts)}
    for v in mission.vehicles:  # parked at the start: home and workspace hold, tasks do not
        assert got[f"hm.{v.id}"].robustness == pytest.approx(v.home.signed_distance(v.start))
        assert got[f"ws.{v.id}"].satisfied
    assert all(not got[f"tr.{t.id}"].satisfied or any(
        t.contains(v.start) for v in mission.vehicles) for t in mission.targets)


# ---- λ per level, whole specs, task activation, blade sides as tasks ---------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from planning.specs import smooth_robustness_of  # noqa: E402
from planning.stl.smooth import SmoothEvaluator, Smoothing  # noqa: E402

TURBINE = load_mission(builtin_scenario("wind_turbine"))
TURBINE_SPEC = MissionSpec.build(TURBINE)


@st.composite
def wandering_fleets(draw):
    """Random smooth-ish paths of the turbine's drones (sums of a few sinusoids around the
    workspace centre), from their starts: some satisfy sub-specs, most violate some."""
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    k = TURBINE_SPEC.length
    t = np.linspace(0.0, 1.0, k)[:, None]
    out = {}
    for vid in TURBINE_SPEC.vehicles:
        start = np.asarray(TURBINE.vehicle(vid).start)
        amp = rng.uniform(0, 3, (3, 3))
        freq = rng.uniform(0.5, 4, (3, 3))
        phase = rng.uniform(0, 2 * np.pi, (3, 3))
        wave = sum(amp[i] * (np.sin(2 * np.pi * freq[i] * t + phase[i]) - np.sin(phase[i]))
                   for i in range(3))
        out[vid] = start + wave
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wandering_fleets(), st.sampled_from([None, Smoothing(10, 10, 40, 30),
                                            Smoothing(3, 20, 100, 5), Smoothing.uniform(10)]))
def test_whole_mission_smooth_robustness_is_sound(fleet, levels):
    """ρ̃ <= ρ for the whole eq. 2 formula and every sub-spec, with the mission's levels
    (default) and others, exact per-window shifts and shared sums alike."""
    exact = TURBINE_SPEC.robustness(fleet)
    by_exact = TURBINE_SPEC.robustness_by_spec(fleet)
    for stable in (True, False):
        smooth = TURBINE_SPEC.smooth_robustness(fleet, smoothing=levels, stable_windows=stable)
        assert smooth <= exact + 1e-9
        by_smooth = TURBINE_SPEC.smooth_by_spec(fleet, smoothing=levels, stable_windows=stable)
        assert all(by_smooth[n] <= by_exact[n] + 1e-9 for n in TURBINE_SPEC.names)


def test_mission_levels_and_the_report_function():
    lam = TURBINE.planner.lambdas
    assert (lam.predicate, lam.boolean) == (TURBINE.planner.smoothing,) * 2
    assert lam.temporal > lam.predicate and lam.top > lam.predicate
    positions = plan()
    assert smooth_robustness_of(MISSION, positions) == pytest.approx(
        MissionSpec.build(MISSION).smooth_robustness(positions, stable_windows=True))


def test_planner_levels_validate():
    data = yaml.safe_load(builtin_scenario("wind_turbine").read_text())
    data["planner"] = {"smoothing": 10.0, "temporal_smoothing": None, "top_smoothing": 20.0}
    m = mission_from_dict(data)
    assert m.planner.lambdas.as_dict() == {"predicate": 10.0, "boolean": 10.0,
                                           "temporal": 10.0, "top": 20.0}
    for bad in (0.0, -1.0, float("inf")):
        data["planner"] = {"temporal_smoothing": bad}
        with pytest.raises(ValueError, match="temporal_smoothing"):
            mission_from_dict(data, "m.yaml")


def test_activation_offset_switches_a_task_out_of_the_top_conjunction(spec):
    """ρ̃ with task q's offset at 10³ equals ρ̃ of the spec without q (to e^{−λ·10³} = 0)."""
    positions = plan()
    tr = spec.subspec("tr.T4").formula
    ev = SmoothEvaluator(spec.signals(positions), spec.mission.planner.lambdas,
                         stable_windows=True, offsets={tr: 1e3})
    off = float(np.asarray(ev.evaluate(spec.formula, 0, 0)).reshape(-1)[0])
    without = MissionSpec.build(MISSION, tasks=[t for t in MISSION.task_ids() if t != "T4"])
    assert off == pytest.approx(without.smooth_robustness(positions, stable_windows=True),
                                abs=1e-12)


def test_blade_sides_are_tasks_of_their_own(spec):
    side = MISSION.blades[0].sides[1].id
    one = MissionSpec.build(MISSION, tasks=["T1", side])
    assert [s.name for s in one.subspecs if s.category == "bla"] == [f"bla.{side}"]
    assert one.subspec(f"bla.{side}").task == MISSION.blades[0].id
    with pytest.raises(ValueError, match="unknown task"):
        MissionSpec.build(MISSION, tasks=["nope"])
