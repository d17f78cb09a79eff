# The paper's wind-turbine inspection at its stated scale (Silano et al., RAS 2025, §5.1):
# a 12 m turbine (tower 10 m, hub at ~11 m), one 7 m blade (rotor shaft → tip), an
# 8 x 20 x 14 m area, 3 drones at the paper's limits {1, 0.7, 1} m/s and m/s², 9 pylon
# targets (2 m boxes: the smallest that reach a smooth margin at λ = 10) and 2 blade sides.
#
# Mission time: the paper's T_N = 13 s cannot be flown at this size at 1 m/s (climbing to
# the nacelle targets alone takes ~10 s each way, a 7 m sweep ~6 s per side), so T_N = 40 s.
# Ts = 0.1 s (not 0.05) keeps the NLP at 401 samples per drone; T_ins, T_bla, Γ_dis, Γ_bla,
# ε, ζ and the weights are Table 2's, λ too for the predicates (the windows and the top
# conjunction have their own, see planning/mission.py PlannerSettings). Planned feasible
# with exact robustness ≈ 0.58 and ρ̃ ≈ 0.36 >= ζ (`executor plan
# scenarios/wind_turbine_full.yaml`, ~2–4 s).
name: wind_turbine_full
description: >
  The paper's turbine at full scale: 12 m turbine, 7 m blade, 8 x 20 x 14 m area,
  3 drones, 9 targets, 1 blade (2 sides), T_N = 40 s, Ts = 0.1 s.
world:
  origin: {lat: 50.0764, lon: 14.418, alt: 250.0}
  workspace: {min: [-4.0, -10.0, 0.0], max: [4.0, 10.0, 14.0]}   # 8 x 20 x 14 m
obstacles:
  # tower, nacelle along y, hub in front (−y); the blade hangs at 6 o'clock, feathered
  # (parked rotor), so its faces look ±x
  - {id: tower, kind: tower, min: [-0.5, -0.5, 0.0], max: [0.5, 0.5, 10.0]}
  - {id: nacelle, kind: nacelle, min: [-0.7, -2.0, 10.0], max: [0.7, 1.5, 12.0]}
  - {id: hub, kind: hub, min: [-0.6, -2.8, 10.2], max: [0.6, -2.0, 11.8]}
  - {id: blade, kind: blade, min: [-0.15, -3.0, 4.0], max: [0.15, -2.0, 10.2]}
targets:
  # 3 x 3 grid behind the tower (y 0.8–2.8), x ∈ {−2.5, 0, 2.5}, z ∈ {2, 6, 10}; the
  # nacelle row (z = 10) needs the zoom camera (uav1 only). Heading −π/2: facing the tower.
  - {id: T1, min: [-3.5, 0.8, 1.0], max: [-1.5, 2.8, 3.0], dwell: 1.0, heading: -1.571}
  - {id: T2, min: [-1.0, 0.8, 1.0], max: [1.0, 2.8, 3.0], dwell: 1.0, heading: -1.571}
  - {id: T3, min: [1.5, 0.8, 1.0], max: [3.5, 2.8, 3.0], dwell: 1.0, heading: -1.571}
  - {id: T4, min: [-3.5, 0.8, 5.0], max: [-1.5, 2.8, 7.0], dwell: 1.0, heading: -1.571}
  - {id: T5, min: [-1.0, 0.8, 5.0], max: [1.0, 2.8, 7.0], dwell: 1.0, heading: -1.571}
  - {id: T6, min: [1.5, 0.8, 5.0], max: [3.5, 2.8, 7.0], dwell: 1.0, heading: -1.571}
  - {id: T7, min: [-3.5, 0.8, 9.0], max: [-1.5, 2.8, 11.0], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T8, min: [-1.0, 0.8, 9.0], max: [1.0, 2.8, 11.0], dwell: 1.0, heading: -1.571, requires: [zoom]}
  - {id: T9, min: [1.5, 0.8, 9.0], max: [3.5, 2.8, 11.0], dwell: 1.0, heading: -1.571, requires: [zoom]}
blades:
  - id: B1
    standoff: 2.5     # Γ_bla
    margin: 1.0       # ε
    sweep_time: 1.5   # T_bla (minimum time in the band; the 4.8 m sweep takes ~5.8 s)
    requires: [lidar]
    sides:
      # faces x = ±0.15; leading edge (tip end, z 4.8) and rotor shaft (z 9.6) at 1.95 m
      # stand-off; coverage boxes span the blade length and the 1.5–3.5 m band
      - id: B1_east
        surface_point: [0.15, -2.5, 7.0]
        normal: [1, 0, 0]
        coverage: {min: [1.2, -4.5, 3.0], max: [3.9, -0.8, 11.0]}
        leading_edge: [2.1, -2.5, 4.8]
        rotor_shaft: [2.1, -2.5, 9.6]
      - id: B1_west
        surface_point: [-0.15, -2.5, 7.0]
        normal: [-1, 0, 0]
        coverage: {min: [-3.9, -4.5, 3.0], max: [-1.2, -0.8, 11.0]}
        leading_edge: [-2.1, -2.5, 4.8]
        rotor_shaft: [-2.1, -2.5, 9.6]
vehicles:
  # PX4 multi-instance ports 14540+i; start hovering at 1 m inside 1.2 m home boxes.
  # uav1 zoom (nacelle row), uav2 and uav3 lidar (blade); uav3 waits in front of the blade.
  # Relaxed limits (replanning): Table 2's 2 m/s and 5 m/s², descending at PX4's default
  # MPC_Z_VEL_MAX_DN 1.5 m/s and MPC_ACC_DOWN_MAX 3 m/s².
  - id: uav1
    url: udpin://127.0.0.1:14540
    autopilot: px4
    # drag feed-forward k (1/s), the online estimator's start: a + k·v is sent so the
    # autopilot need not pay drag from tracking error (PX4 SIH: SIH_KDV 1.0 on 1 kg)
    drag_feedforward: 1.0
    start: [-2.5, 4.5, 1.0]
    home: {min: [-3.1, 3.9, 0.0], max: [-1.9, 5.1, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.0]}
      acceleration: {min: [-5.0, -5.0, -3.0], max: [5.0, 5.0, 5.0]}
    capabilities: [zoom]
  - id: uav2
    url: udpin://127.0.0.1:14541
    autopilot: px4
    drag_feedforward: 1.0
    start: [2.5, 4.5, 1.0]
    home: {min: [1.9, 3.9, 0.0], max: [3.1, 5.1, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.0]}
      acceleration: {min: [-5.0, -5.0, -3.0], max: [5.0, 5.0, 5.0]}
    capabilities: [lidar]
  - id: uav3
    url: udpin://127.0.0.1:14542
    autopilot: px4
    drag_feedforward: 1.0
    start: [0.0, -6.0, 1.0]
    home: {min: [-0.6, -6.6, 0.0], max: [0.6, -5.4, 2.0]}
    limits: {velocity: [1.0, 0.7, 1.0], acceleration: [1.0, 0.7, 1.0]}
    relaxed_limits:
      velocity: {min: [-2.0, -2.0, -1.5], max: [2.0, 2.0, 2.0]}
      acceleration: {min: [-5.0, -5.0, -3.0], max: [5.0, 5.0, 5.0]}
    capabilities: [lidar]
timing: {ts: 0.1, horizon: 40.0, home_hold: 1.0}   # Ts, T_N, T_hm
safety: {separation: 1.0, replan_threshold: 1.0}     # Γ_dis, η
# λ of Table 2 for the predicates; the □/◇ windows and the top conjunction get their own
# (planning/mission.py PlannerSettings: at λ = 10 everywhere eq. 5's ρ̃ >= ζ has no solution)
planner: {smoothing: 10.0, temporal_smoothing: 40.0, top_smoothing: 30.0, margin: 0.2}
weights: {tr: 1.0, bla: 1.0, ws: 2.0, hm: 1.0, obs: 4.0, dis: 3.0}   # Table 2 (eq. 6)
