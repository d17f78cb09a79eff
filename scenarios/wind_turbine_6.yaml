# A larger inspection than the paper's: a two-bladed turbine parked with its rotor vertical (one
# blade up, one down, both feathered so their faces look east and west), 24 pylon targets on
# the back of the tower and nacelle, and 6 drones with different payloads. Owner: planning.
#
# It exercises what the paper's mock-up does not: two blades (4 sides), 6 drones (15 pairs for
# the mutual distance), 24 targets, T_N = 30 s, and asymmetric vertical limits that PX4 flies
# as configured by default (MPC_Z_VEL_MAX_UP 3 m/s, MPC_Z_VEL_MAX_DN 1.5 m/s, MPC_ACC_UP_MAX
# 4 m/s², MPC_ACC_DOWN_MAX 3 m/s², MPC_ACC_HOR_MAX 5 m/s² on ‖(x, y)‖, MPC_XY_VEL_MAX 12 m/s):
# every drone climbs faster than it descends, nominally and when replanning, and the relaxed
# limits stay within those parameters (per horizontal axis 3 m/s² <= 5/√2).
#
# Planned feasibly by `executor plan scenarios/wind_turbine_6.yaml` (see bench/plan_bench.py
# for the time it takes; the test tests/planning/test_scale.py plans it).
name: wind_turbine_6
description: >
  Two-bladed turbine (blades up and down), 24 pylon targets, 6 drones (2 zoom, 2 lidar,
  2 plain), T_N = 30 s, Ts = 0.05 s, asymmetric vertical limits within PX4's defaults.
world:
  origin: {lat: 50.0764, lon: 14.418, alt: 250.0}
  workspace: {min: [-6.0, -4.5, 0.0], max: [6.0, 5.0, 8.5]}
obstacles:
  - {id: tower, kind: tower, min: [-0.3, -0.3, 0.0], max: [0.3, 0.3, 4.0]}
  - {id: nacelle, kind: nacelle, min: [-0.4, -0.8, 4.0], max: [0.4, 0.7, 4.7]}
  - {id: hub, kind: hub, min: [-0.35, -1.15, 4.0], max: [0.35, -0.8, 4.7]}
  - {id: blade_down, kind: blade, min: [-0.05, -1.2, 2.2], max: [0.05, -0.75, 4.0]}
  - {id: blade_up, kind: blade, min: [-0.05, -1.2, 4.7], max: [0.05, -0.75, 6.5]}
targets:
  # 4 columns (x −1.5 … 1.5) x 6 rows (z 1.0 … 5.0) of 2 m boxes behind the tower (y 0.3–2.3);
  # the two top rows (nacelle level and above) need the zoom camera (uav1, uav2).
  - {id: T1, min: [-2.5, 0.3, 0.0], max: [-0.5, 2.3, 2.0], dwell: 1.0, heading: -1.571}
  - {id: T2, min: [-1.5, 0.3, 0.0], max: [0.5, 2.3, 2.0], dwell: 1.0, heading: -1.571}
  - {id: T3, min: [-0.5, 0.3, 0.0], max: [1.5, 2.3, 2.0], dwell: 1.0, heading: -1.571}
  - {id: T4, min: [0.5, 0.3, 0.0], max: [2.5, 2.3, 2.0], dwell: 1.0, heading: -1.571}
  - {id: T5, min: [-2.5, 0.3, 0.8], max: [-0.5, 2.3, 2.8], dwell: 1.0, heading: -1.571}
  - {id: T6, min: [-1.5, 0.3, 0.8], max: [0.5, 2.3, 2.8], dwell: 1.0, heading: -1.571}
  - {id: T7, min: [-0.5, 0.3, 0.8], max: [1.5, 2.3, 2.8], dwell: 1.0, heading: -1.571}
  - {id: T8, min: [0.5, 0.3, 0.8], max: [2.5, 2.3, 2.8], dwell: 1.0, heading: -1.571}
  - {id: T9, min: [-2.5, 0.3, 1.6], max: [-0.5, 2.3, 3.6], dwell: 1.0, heading: -1.571}
  - {id: T10, min: [-1.5, 0.3, 1.6], max: [0.5, 2.3, 3.6], dwell: 1.0, heading: -1.571}
  - {id: T11, min: [-0.5, 0.3, 1.6], max: [1.5, 2.3, 3.6], dwell: 1.0, heading: -1.571}
  - {id: T12, min: [0.5, 0.3, 1.6], max: [2.5, 2.3, 3.6], dwell: 1.0, heading: -1.571}
  - {id: T13, min: [-2.5, 0.3, 2.4], max: [-0.5, 2.3, 4.4], dwell: 1.0, heading: -1.571}
  - {id: T14, min: [-1.5, 0.3, 2.4], max: [0.5, 2.3, 4.4], dwell: 1.0, heading: -1.571}
  - {id: T15, min: [-0.5, 0.3, 2.4], max: [1.5, 2.3, 4.4], dwell: 1.0, heading: -1.571}
  - {id: T16, min: [0.5, 0.3, 2.4], max: [2.5, 2.3, 4.4], dwell: 1.0, heading: -1.571}
  - {id: T17, min: [-2.5, 0.3, 3.2], max: [-0.5, 2.3, 5.2], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T18, min: [-1.5, 0.3, 3.2], max: [0.5, 2.3, 5.2], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T19, min: [-0.5, 0.3, 3.2], max: [1.5, 2.3, 5.2], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T20, min: [0.5, 0.3, 3.2], max: [2.5, 2.3, 5.2], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T21, min: [-2.5, 0.3, 4.0], max: [-0.5, 2.3, 6.0], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T22, min: [-1.5, 0.3, 4.0], max: [0.5, 2.3, 6.0], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T23, min: [-0.5, 0.3, 4.0], max: [1.5, 2.3, 6.0], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T24, min: [0.5, 0.3, 4.0], max: [2.5, 2.3, 6.0], dwell: 1.0, heading: -1.571, requires: [zoom]}
blades:
  # faces x = ±0.05; leading edge (tip end) and rotor shaft (hub end) at 1.9 m stand-off, 0.6 m
  # apart along the blade; coverage boxes span the blade and the band (1.2–3.8 m from the axis)
  - id: B1
    standoff: 2.5
    margin: 1.0
    sweep_time: 1.5
    requires: [lidar]
    sides:
      - id: B1_east
        surface_point: [0.05, -0.975, 3.1]
        normal: [1.0, 0.0, 0.0]
        coverage: {min: [1.2, -2.3, 1.8], max: [3.8, 0.2, 4.4]}
        leading_edge: [1.95, -0.975, 2.5]
        rotor_shaft: [1.95, -0.975, 3.1]
      - id: B1_west
        surface_point: [-0.05, -0.975, 3.1]
        normal: [-1.0, 0.0, 0.0]
        coverage: {min: [-3.8, -2.3, 1.8], max: [-1.2, 0.2, 4.4]}
        leading_edge: [-1.95, -0.975, 2.5]
        rotor_shaft: [-1.95, -0.975, 3.1]
  - id: B2
    standoff: 2.5
    margin: 1.0
    sweep_time: 1.5
    requires: [lidar]
    sides:
      - id: B2_east
        surface_point: [0.05, -0.975, 5.6]
        normal: [1.0, 0.0, 0.0]
        coverage: {min: [1.2, -2.3, 4.6], max: [3.8, 0.2, 7.0]}
        leading_edge: [1.95, -0.975, 6.2]
        rotor_shaft: [1.95, -0.975, 5.6]
      - id: B2_west
        surface_point: [-0.05, -0.975, 5.6]
        normal: [-1.0, 0.0, 0.0]
        coverage: {min: [-3.8, -2.3, 4.6], max: [-1.2, 0.2, 7.0]}
        leading_edge: [-1.95, -0.975, 6.2]
        rotor_shaft: [-1.95, -0.975, 5.6]
vehicles:
  # PX4 multi-instance SITL ports 14540+i. Nominal limits: 1 m/s and 1 m/s² horizontally,
  # climb 1 m/s / 1 m/s², descend 0.8 m/s / 0.8 m/s²; relaxed (replanning, §4.3): 2 m/s and
  # 3 m/s² horizontally, climb 2.5 m/s / 3 m/s², descend 1.5 m/s / 2.5 m/s² (within PX4's
  # defaults above). uav1, uav2 zoom (top rows); uav5, uav6 lidar (blades); uav3, uav4 plain.
  - id: uav1
    url: udpin://127.0.0.1:14540
    autopilot: px4
    # drag feed-forward k (1/s), the online estimator's start: a + k·v is sent so the
    # autopilot need not pay drag from tracking error (PX4 SIH: SIH_KDV 1.0 on 1 kg)
    drag_feedforward: 1.0
    start: [-3.0, 3.6, 1.0]
    home: {min: [-3.5, 3.1, 0.0], max: [-2.5, 4.1, 2.0]}
    limits:
      velocity: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
      acceleration: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.5]}
      acceleration: {min: [-3.0, -3.0, -2.5], max: [3.0, 3.0, 3.0]}
    capabilities: [zoom]
  - id: uav2
    url: udpin://127.0.0.1:14541
    autopilot: px4
    drag_feedforward: 1.0
    start: [3.0, 3.6, 1.0]
    home: {min: [2.5, 3.1, 0.0], max: [3.5, 4.1, 2.0]}
    limits:
      velocity: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
      acceleration: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.5]}
      acceleration: {min: [-3.0, -3.0, -2.5], max: [3.0, 3.0, 3.0]}
    capabilities: [zoom]
  - id: uav3
    url: udpin://127.0.0.1:14542
    autopilot: px4
    drag_feedforward: 1.0
    start: [-1.0, 3.6, 1.0]
    home: {min: [-1.5, 3.1, 0.0], max: [-0.5, 4.1, 2.0]}
    limits:
      velocity: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
      acceleration: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.5]}
      acceleration: {min: [-3.0, -3.0, -2.5], max: [3.0, 3.0, 3.0]}
    capabilities: []
  - id: uav4
    url: udpin://127.0.0.1:14543
    autopilot: px4
    drag_feedforward: 1.0
    start: [1.0, 3.6, 1.0]
    home: {min: [0.5, 3.1, 0.0], max: [1.5, 4.1, 2.0]}
    limits:
      velocity: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
      acceleration: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.5]}
      acceleration: {min: [-3.0, -3.0, -2.5], max: [3.0, 3.0, 3.0]}
    capabilities: []
  - id: uav5
    url: udpin://127.0.0.1:14544
    autopilot: px4
    drag_feedforward: 1.0
    start: [-2.5, -3.2, 1.0]
    home: {min: [-3.0, -3.7, 0.0], max: [-2.0, -2.7, 2.0]}
    limits:
      velocity: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
      acceleration: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.5]}
      acceleration: {min: [-3.0, -3.0, -2.5], max: [3.0, 3.0, 3.0]}
    capabilities: [lidar]
  - id: uav6
    url: udpin://127.0.0.1:14545
    autopilot: px4
    drag_feedforward: 1.0
    start: [2.5, -3.2, 1.0]
    home: {min: [2.0, -3.7, 0.0], max: [3.0, -2.7, 2.0]}
    limits:
      velocity: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
      acceleration: {min: [-1.0, -1.0, -0.8], max: [1.0, 1.0, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.5]}
      acceleration: {min: [-3.0, -3.0, -2.5], max: [3.0, 3.0, 3.0]}
    capabilities: [lidar]
timing: {ts: 0.05, horizon: 30.0, home_hold: 1.0}
safety: {separation: 1.0, replan_threshold: 1.0}
planner: {smoothing: 10.0, temporal_smoothing: 40.0, top_smoothing: 30.0, margin: 0.2}
weights: {tr: 1.0, bla: 1.0, ws: 2.0, hm: 1.0, obs: 4.0, dis: 3.0}
