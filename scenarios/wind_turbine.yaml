# Compact mock-up of the paper's wind-turbine inspection (Silano et al., RAS 2025, §5.1,
# Table 2) at the paper's limits and timing. Owner: planning (optimiser). ENU metres, tower foot
# at the origin, rotor axis along y (the rotor faces −y), yaw 0 = +x.
#
# Why a mock-up and not the paper's 12 m turbine: with λ = 10 the smooth robustness of "stay in a
# box for T_ins" is ~0.48 m below the exact value, so target boxes must be ~2 m to reach a
# useful margin; and at 1 m/s nine 1 s dwells plus a 1.5 s sweep fit in T_N = 13 s only when
# the tasks are ~1 m apart. The full-scale geometry is scenarios/wind_turbine_full.yaml (with a
# longer mission time). Everything else is the paper's Table 2.
#
# Checked with `executor plan scenarios/wind_turbine.yaml`: exact robustness > ζ = 0.2 for
# every sub-specification and the smooth robustness of eq. 5 above ζ too (ρ̃ ≈ 0.33 with the
# λ per level below; see the planning tests and bench/plan_bench.py).
name: wind_turbine
description: >
  Compact mock-up of the paper's wind-turbine inspection: 3 drones, 9 pylon targets,
  1 blade (2 sides), T_N = 13 s, Ts = 0.05 s, the paper's limits and STL parameters.
world:
  origin: {lat: 50.0764, lon: 14.418, alt: 250.0}
  # 8 x 7 x 6 m: room for the blade stand-off (2.5 ± 1 m) on both sides of the blade
  workspace: {min: [-4.0, -3.5, 0.0], max: [4.0, 3.5, 6.0]}
obstacles:
  # a 3.6 m turbine: tower, nacelle along y, hub in front (−y), one blade hanging down at
  # 6 o'clock. The rotor is parked with the blade feathered (pitch 90°), so the blade's two
  # faces look east (+x) and west (−x): the sides are swept along the fast axes x and z.
  - {id: tower, kind: tower, min: [-0.25, -0.25, 0.0], max: [0.25, 0.25, 3.0]}
  - {id: nacelle, kind: nacelle, min: [-0.35, -0.7, 3.0], max: [0.35, 0.6, 3.6]}
  - {id: hub, kind: hub, min: [-0.3, -1.0, 3.0], max: [0.3, -0.7, 3.6]}
  - {id: blade, kind: blade, min: [-0.05, -1.05, 1.6], max: [0.05, -0.65, 3.0]}
targets:
  # 9 pylon targets behind the tower (+y side, away from the blade work), a 3 x 3 grid of 2 m
  # boxes with centres 1 m apart (x ∈ {−1, 0, 1}, z ∈ {1.4, 2.4, 3.4}, y = 1): ~2 m boxes are
  # the smallest that reach a smooth margin at λ = 10, ~1 m spacing lets 9 dwells fit in 13 s.
  # The boxes overlap the tower's back; a drone inspects from ≥ 0.45 m behind the tower face.
  # Heading −π/2: the camera looks along −y at the tower. The top row (nacelle level) needs the
  # zoom camera, which only uav1 carries.
  - {id: T1, min: [-2.0, 0.0, 0.4], max: [0.0, 2.0, 2.4], dwell: 1.0, heading: -1.571}
  - {id: T2, min: [-1.0, 0.0, 0.4], max: [1.0, 2.0, 2.4], dwell: 1.0, heading: -1.571}
  - {id: T3, min: [0.0, 0.0, 0.4], max: [2.0, 2.0, 2.4], dwell: 1.0, heading: -1.571}
  - {id: T4, min: [-2.0, 0.0, 1.4], max: [0.0, 2.0, 3.4], dwell: 1.0, heading: -1.571}
  - {id: T5, min: [-1.0, 0.0, 1.4], max: [1.0, 2.0, 3.4], dwell: 1.0, heading: -1.571}
  - {id: T6, min: [0.0, 0.0, 1.4], max: [2.0, 2.0, 3.4], dwell: 1.0, heading: -1.571}
  - {id: T7, min: [-2.0, 0.0, 2.4], max: [0.0, 2.0, 4.4], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T8, min: [-1.0, 0.0, 2.4], max: [1.0, 2.0, 4.4], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T9, min: [0.0, 0.0, 2.4], max: [2.0, 2.0, 4.4], dwell: 1.0, heading: -1.571, requires: [zoom]}
blades:
  - id: B1
    standoff: 2.5     # Γ_bla
    margin: 1.0       # ε: the drone stays 1.5–3.5 m from the blade face
    sweep_time: 1.5   # T_bla
    requires: [lidar]
    sides:
      # surface planes are the blade faces x = ±0.05; leading edge (tip end) and rotor shaft
      # (hub end) at 1.9 m stand-off, 0.5 m apart in z so a rest-to-rest sweep takes ~T_bla.
      # Coverage boxes span the blade and the band (x 1.2–3.8 m from the axis).
      - id: B1_east
        surface_point: [0.05, -0.85, 2.3]
        normal: [1.0, 0.0, 0.0]
        coverage: {min: [1.2, -2.1, 1.2], max: [3.8, 0.4, 3.4]}
        leading_edge: [1.9, -0.85, 1.9]
        rotor_shaft: [1.9, -0.85, 2.4]
      - id: B1_west
        surface_point: [-0.05, -0.85, 2.3]
        normal: [-1.0, 0.0, 0.0]
        coverage: {min: [-3.8, -2.1, 1.2], max: [-1.2, 0.4, 3.4]}
        leading_edge: [-1.9, -0.85, 1.9]
        rotor_shaft: [-1.9, -0.85, 2.4]
vehicles:
  # PX4 multi-instance SITL ports 14540+i. Start hovering at 1 m inside 1.8 x 1.6 m home boxes
  # (PX4 SIH holds a hover within 0.4-0.6 m of its setpoint by its own GPS estimate: a 1.2 m box
  # left it no margin);
  # uav1/uav2 behind the targets, uav3 in front of the blade between its two sides. The MILP
  # gives the whole blade to one lidar drone (paper §4.2); the STL optimiser may split the two
  # sides between uav2 and uav3 (it usually does: §5.2, the STL may reassign tasks).
  # Capabilities: uav1 zoom camera (the only one for the top row), uav2 and uav3 lidar (the
  # only ones for the blade): every drone lacks something, so the tasks must be shared.
  # Paper limits {1, 0.7, 1} m/s and m/s² (y is the slow axis), relaxed 2 m/s and 5 m/s²
  # for replanning (event-triggered replanner, §4.3) — except descending: PX4 descends at
  # most MPC_Z_VEL_MAX_DN = 1.5 m/s and MPC_ACC_DOWN_MAX = 3 m/s² by default, so the relaxed
  # descent is 1.5 m/s and 3 m/s² (climb 2 m/s < MPC_Z_VEL_MAX_UP 3). In flight the
  # replanner also caps every relaxed limit at the vehicle's own parameters
  # (planning.replan.AutopilotLimits).
  - id: uav1
    url: udpin://127.0.0.1:14540
    autopilot: px4
    # drag feed-forward k (1/s), the online estimator's start: a + k·v is sent so the
    # autopilot need not pay drag from tracking error (PX4 SIH: SIH_KDV 1.0 on 1 kg)
    drag_feedforward: 1.0
    start: [-1.2, 2.2, 1.0]
    home: {min: [-2.1, 1.4, 0.0], max: [-0.3, 3.0, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.0]}
      acceleration: {min: [-5.0, -5.0, -3.0], max: [5.0, 5.0, 5.0]}
    capabilities: [zoom]
  - id: uav2
    url: udpin://127.0.0.1:14541
    autopilot: px4
    drag_feedforward: 1.0
    start: [1.2, 2.2, 1.0]
    home: {min: [0.3, 1.4, 0.0], max: [2.1, 3.0, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.0]}
      acceleration: {min: [-5.0, -5.0, -3.0], max: [5.0, 5.0, 5.0]}
    capabilities: [lidar]
  - id: uav3
    url: udpin://127.0.0.1:14542
    autopilot: px4
    drag_feedforward: 1.0
    start: [0.0, -2.0, 1.0]
    home: {min: [-0.9, -2.8, 0.0], max: [0.9, -1.2, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.0]}
      acceleration: {min: [-5.0, -5.0, -3.0], max: [5.0, 5.0, 5.0]}
    capabilities: [lidar]
# Ts, T_N, T_hm (last second at home), T_st (the plan is home 0.5 s before that)
timing: {ts: 0.05, horizon: 13.0, home_hold: 1.0, home_settle: 0.5}
safety: {separation: 1.0, replan_threshold: 1.0}      # Γ_dis, η
# λ of Table 2 for the predicates; the □/◇ windows and the top conjunction get their own
# (planning/mission.py PlannerSettings: at λ = 10 everywhere eq. 5's ρ̃ >= ζ has no solution)
planner: {smoothing: 10.0, temporal_smoothing: 40.0, top_smoothing: 30.0, margin: 0.2}
# wSTL weights of Table 2, used by `executor plan --weighted` (eq. 6)
weights: {tr: 1.0, bla: 1.0, ws: 2.0, hm: 1.0, obs: 4.0, dis: 3.0}
