"""Mission files: the inspection problem of paper §3 and §5.1, validated with pydantic.

A mission is written once in YAML (see ``scenarios/wind_turbine.yaml``) and holds every quantity
of the paper's problem: the ENU world with its geodetic origin, the workspace box, obstacles,
target areas with dwell time T_ins, blade sides with stand-off Γ_bla ± ε and sweep time T_bla,
the heterogeneous fleet, the timing (Ts, T_N), the safety parameters (Γ_dis, η), the smooth
robustness parameters (λ, ζ) and optional wSTL weights.

All positions are in the mission's ENU frame (metres); angles in radians, ENU yaw (0 = +x,
counter-clockwise). :func:`load_mission` raises :class:`MissionError` whose message is one line
``FILE: field.path: problem`` (``FILE: line N: …`` for errors found while reading the YAML).

Rules for a mission file (checked before any long work starts)
=============================================================
File
  A regular file (a FIFO, device or directory is refused without being read) of at most
  :data:`MAX_MISSION_BYTES` (1 MiB; the paper scenario is 7 KB), UTF-8 text (a UTF-8 BOM is
  allowed; UTF-16/32 is refused with a hint to save as UTF-8). One YAML document, a mapping;
  nesting at most :data:`MAX_YAML_DEPTH` levels and at most :data:`MAX_YAML_NODES` nodes once
  aliases are expanded (no "billion laughs"), no recursive aliases, mapping keys are text and
  appear once per mapping (a duplicate key is an error naming it: YAML would silently keep the
  last one). Unknown keys are errors.
Numbers
  Every number is finite (``.inf``/``.nan`` are refused anywhere); coordinates are ENU metres
  within ±:data:`MAX_COORDINATE` of ``world.origin``; velocity/acceleration limits at most
  :data:`MAX_LIMIT` per axis.
Ids
  Vehicle ids match :data:`VEHICLE_ID_PATTERN` (``^[A-Za-z0-9_-]{1,32}$``: a Zenoh key chunk on
  the status bus); obstacle, target, blade and blade-side ids match :data:`ID_PATTERN`
  (``^[A-Za-z0-9_-]{1,64}$``, they name sub-specifications such as ``tr.T1``). All ids are
  unique across the mission. The mission ``name`` is 1–64 of the same characters.
Vehicles (at most :data:`MAX_VEHICLES`)
  ``url``: ``SCHEME://HOST:PORT`` with SCHEME one of :data:`VEHICLE_URL_SCHEMES` (``udp`` is
  ``udpin``), PORT 1–65535, HOST an IPv4 address or a host name (pymavlink cannot use IPv6), no
  path, query or user; or ``serial:///dev/ttyUSB0:57600`` (``?baud=N`` also accepted). Two
  vehicles on the same URL need distinct explicit ``sysid``.
  ``signing_key`` (optional): path of the vehicle's MAVLink 2 signing key file (64 hex
  characters); ``~`` is expanded and a relative path is taken from the mission file's folder
  (:func:`load_mission` stores it absolute). The file is read only when a link is opened; a value
  that *is* 64 hex characters is refused (the secret itself does not belong in a mission).
  ``drag_feedforward`` (optional): the initial linear drag coefficient k (1/s, 0 ≤ k ≤
  :data:`MAX_DRAG_FEEDFORWARD`): the acceleration setpoint becomes a + k·v; the online
  estimator starts from it. ``home_tolerance`` (default 0.5 m, 0–:data:`MAX_HOME_TOLERANCE`):
  how far outside its home box the preflight still accepts a vehicle on the ground.
  ``limits.yaw_rate`` / ``limits.yaw_acceleration`` bound the planned heading (rad/s at most
  2π, rad/s² at most 4π; defaults 60°/s and 60°/s², what stock PX4 SIH and ArduCopter
  follow); a value in degrees is refused with its radian value. ``relaxed_limits`` are
  never tighter than ``limits``.
  ``start``: the point the drone takes off to and where its plan begins (t = 0). It must be
  inside its home box and *strictly* inside the workspace: on a workspace face (e.g. z = 0 on
  the floor) the workspace specification ws.<id> would be exactly 0 at t = 0 and no plan could
  pass, so the validator says which coordinate to raise above (or lower below) which bound. The
  ground is not part of the workspace: a drone on the ground is checked against its home box
  (with ``home_tolerance``) by the preflight, not by the STL specification.
Targets
  ``heading`` (optional) is ENU yaw in radians within [−π, 2π) (both the [−π, π] and the
  [0, 2π) conventions); a heading in degrees (e.g. 90) is refused with its radian value.
  ``dwell`` and blade ``sweep_time`` must fit in the horizon.
Timing
  ``ts`` (setpoint period) in [:data:`TS_MIN`, :data:`TS_MAX`) s: PX4 leaves offboard control
  when setpoints arrive at 2 Hz or less (docs.px4.io, flight_modes/offboard), and 100 Hz is the
  most the executor streams; ``horizon`` a whole number of ``ts``; ``home_hold`` shorter than
  the horizon. Vehicles × samples (N + 1 per vehicle) at most :data:`MAX_VEHICLE_SAMPLES`.
Memory
  :func:`load_mission` (``plannable=True``, the default) also refuses a mission the planner
  could not hold in this machine's memory (:func:`planner_memory_estimate`, measured with
  ``tests/inputs/planner_memory.py``; the limit is physical memory, a cgroup limit or
  ``ulimit -v``, whichever is lowest), with both figures.
"""

from planning.mission.loading import (
    SCENARIO_DIR,
    builtin_scenario,
    load_mission,
    parse_mission_yaml,
)
from planning.mission.models import (
    HEADING_MAX,
    HEADING_MIN,
    ID_PATTERN,
    MAX_COORDINATE,
    MAX_DESCRIPTION,
    MAX_DRAG_FEEDFORWARD,
    MAX_HOME_TOLERANCE,
    MAX_ITEMS,
    MAX_LIMIT,
    MAX_MISSION_BYTES,
    MAX_SIDES,
    MAX_VEHICLE_SAMPLES,
    MAX_VEHICLES,
    MAX_YAML_DEPTH,
    MAX_YAML_NODES,
    PLANNER_BASE_BYTES,
    PLANNER_BYTES_PER_BOX_SAMPLE,
    PLANNER_BYTES_PER_PAIR_SAMPLE,
    PLANNER_BYTES_PER_VEHICLE_SAMPLE,
    TS_MAX,
    TS_MIN,
    VEHICLE_ID_PATTERN,
    VEHICLE_URL_SCHEMES,
    AxisLimits,
    Blade,
    BladeSide,
    Box,
    Coordinate,
    GeodeticOrigin,
    Limits,
    Mission,
    MissionError,
    Obstacle,
    PlannerSettings,
    PositiveFloat,
    Safety,
    Target,
    ThingId,
    Timing,
    Vec3,
    Vehicle,
    Weights,
    World,
    validate_vehicle_url,
)
from planning.mission.validation import (
    check_plannable,
    memory_limit,
    mission_from_dict,
    mission_to_dict,
    planner_memory_estimate,
)

__all__ = [
    "AxisLimits",
    "Blade",
    "BladeSide",
    "Box",
    "Coordinate",
    "GeodeticOrigin",
    "HEADING_MAX",
    "HEADING_MIN",
    "ID_PATTERN",
    "Limits",
    "MAX_COORDINATE",
    "MAX_DESCRIPTION",
    "MAX_DRAG_FEEDFORWARD",
    "MAX_HOME_TOLERANCE",
    "MAX_ITEMS",
    "MAX_LIMIT",
    "MAX_MISSION_BYTES",
    "MAX_SIDES",
    "MAX_VEHICLES",
    "MAX_VEHICLE_SAMPLES",
    "MAX_YAML_DEPTH",
    "MAX_YAML_NODES",
    "Mission",
    "MissionError",
    "Obstacle",
    "PLANNER_BASE_BYTES",
    "PLANNER_BYTES_PER_BOX_SAMPLE",
    "PLANNER_BYTES_PER_PAIR_SAMPLE",
    "PLANNER_BYTES_PER_VEHICLE_SAMPLE",
    "PlannerSettings",
    "PositiveFloat",
    "SCENARIO_DIR",
    "Safety",
    "TS_MAX",
    "TS_MIN",
    "Target",
    "ThingId",
    "Timing",
    "VEHICLE_ID_PATTERN",
    "VEHICLE_URL_SCHEMES",
    "Vec3",
    "Vehicle",
    "Weights",
    "World",
    "builtin_scenario",
    "check_plannable",
    "load_mission",
    "memory_limit",
    "mission_from_dict",
    "mission_to_dict",
    "parse_mission_yaml",
    "planner_memory_estimate",
    "validate_vehicle_url",
]
