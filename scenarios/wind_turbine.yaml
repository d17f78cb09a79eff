# DRAFT geometry (to be tuned for feasibility by the planner work): compact mock-up of the
# paper's wind turbine (Silano et al., RAS 2025, §5.1, Table 2) at the paper's limits and timing.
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
  - {id: T1, min: [-1.5, -1.5, 0.8], max: [0.5, 0.5, 2.8], dwell: 1.0, heading: 0.785}
  - {id: T2, min: [-0.5, -1.5, 0.8], max: [1.5, 0.5, 2.8], dwell: 1.0, heading: 2.356}
  - {id: T3, min: [-1.5, -1.5, 2.0], max: [0.5, 0.5, 4.0], dwell: 1.0, heading: 0.785, requires: [zoom]}
  - {id: T4, min: [-0.5, -1.5, 2.0], max: [1.5, 0.5, 4.0], dwell: 1.0, heading: 2.356, requires: [zoom]}
  - {id: T5, min: [-1.5, -2.0, 3.2], max: [0.5, 0.0, 5.2], dwell: 1.0, heading: 1.571}
  - {id: T6, min: [-0.5, -2.0, 3.2], max: [1.5, 0.0, 5.2], dwell: 1.0, heading: 1.571}
  - {id: T7, min: [-2.5, -1.0, 3.2], max: [-0.5, 1.0, 5.2], dwell: 1.0, heading: 0.0, requires: [zoom]}
  - {id: T8, min: [0.5, -1.0, 3.2], max: [2.5, 1.0, 5.2], dwell: 1.0, heading: 3.142}
  - {id: T9, min: [-1.0, -0.8, 4.6], max: [1.0, 1.2, 6.6], dwell: 1.0, heading: -1.571}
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
