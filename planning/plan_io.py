"""Plan files: a self-contained ``plan.mcap`` that replanning and flying can start from.

Channels (all defined here, in :data:`TOPICS`; JSON channels use message encoding ``json`` with a
``jsonschema`` schema; Foxglove channels use ``protobuf`` with the ``foxglove.*`` schemas):

====================================  ==========  =============================================
topic                                 encoding    content (one message unless said otherwise)
====================================  ==========  =============================================
``/stlfleet/mission``                 json        the complete mission (``mission_to_dict``)
``/stlfleet/plan``                    json        format version, feasible, weighted, exact
                                                  robustness (overall and per sub-spec), the
                                                  assignment (TaskVisit per drone) and solver
                                                  statistics (``Plan.stats``)
``/stlfleet/trajectory/<vehicle>``    json        {t, p, v, a, yaw}: the K samples at Ts
``/stlfleet/scene``                   protobuf    foxglove.SceneUpdate: workspace, obstacles,
                                                  targets, blade coverage boxes (cubes) and each
                                                  drone's path (LinePrimitive), frame ``world``
``/stlfleet/pose/<vehicle>``          protobuf    foxglove.PoseInFrame per sample, log time t_k
====================================  ==========  =============================================

Log times: a plan file is stamped at the plan's creation (wall clock, ``stats["created_unix_ns"]``,
set when it is first written and kept when a plan read back is written again) plus the mission
time t of each sample, so Foxglove shows the plan on the day it was made and its poses 0…T_N
later, like a flight log (which embeds the plan at the flight's start wall time). The mission
time itself is the ``t`` of ``/stlfleet/trajectory/<vehicle>`` (from 0). :func:`write_plan`
writes atomically (:func:`planning.files.atomic_open`): on any error nothing is left at the
target path. :func:`write_plan_channels` writes the same channels into an already open
``mcap.writer.Writer`` (the flight log embeds the plan this way); :func:`plan_from_mcap_reader`
reads them back from an ``mcap`` reader. :func:`read_plan` raises :class:`PlanFileError` with one
line for a file that is not a plan, is truncated or fails validation.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from planning.files import atomic_open
from planning.mission import MissionError, mission_from_dict, mission_to_dict
from planning.trajectory import Plan, TaskVisit, VehicleTrajectory

FORMAT_VERSION = 1
FRAME_ID = "world"
MISSION_TOPIC = "/stlfleet/mission"
PLAN_TOPIC = "/stlfleet/plan"
TRAJECTORY_PREFIX = "/stlfleet/trajectory/"
SCENE_TOPIC = "/stlfleet/scene"
POSE_PREFIX = "/stlfleet/pose/"
TOPICS = {
    "mission": MISSION_TOPIC,
    "plan": PLAN_TOPIC,
    "trajectory": TRAJECTORY_PREFIX + "{vehicle}",
    "scene": SCENE_TOPIC,
    "pose": POSE_PREFIX + "{vehicle}",
}
JSON_SCHEMAS = {
    MISSION_TOPIC: ("stlfleet.Mission", {"type": "object", "title": "stlfleet mission"}),
    PLAN_TOPIC: ("stlfleet.Plan", {"type": "object", "title": "stlfleet plan report",
                                   "required": ["version", "feasible", "robustness"]}),
    TRAJECTORY_PREFIX: ("stlfleet.Trajectory", {
        "type": "object", "title": "sampled trajectory",
        "required": ["vehicle_id", "t", "p", "v", "a", "yaw"]}),
}


class PlanFileError(ValueError):
    """A file that is not a readable plan; ``str()`` is one line naming the file."""


CREATED_KEY = "created_unix_ns"  # Plan.stats key: wall time the plan was first written, ns


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


def plan_stamp_ns(plan: Plan) -> int:
    """The plan's creation wall time (ns since the Unix epoch), recorded in ``plan.stats`` the
    first time it is asked for (so writing the same plan twice gives the same stamps)."""
    value = plan.stats.get(CREATED_KEY)
    if not isinstance(value, int) or value <= 0:
        value = time.time_ns()
        plan.stats[CREATED_KEY] = value
    return value


def _finite(value: Any) -> Any:
    """JSON-safe copy: NaN/inf floats become None, numpy types plain Python."""
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.ndarray):
        return _finite(value.tolist())
    if isinstance(value, np.generic):
        return _finite(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, int | str | bool) or value is None:
        return value
    return str(value)


def plan_report(plan: Plan) -> dict[str, Any]:
    """The ``/stlfleet/plan`` message body."""
    return _finite({
        "version": FORMAT_VERSION,
        "feasible": plan.feasible,
        "weighted": plan.weighted,
        "robustness": plan.robustness,
        "specs": plan.specs,
        "assignment": {vid: [vars(v) for v in visits] for vid, visits in plan.assignment.items()},
        "vehicles": list(plan.trajectories),
        "stats": plan.stats,
    })


class _JsonChannels:
    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}

    def channel(self, topic: str) -> int:
        if topic not in self.channels:
            key = TRAJECTORY_PREFIX if topic.startswith(TRAJECTORY_PREFIX) else topic
            name, schema = JSON_SCHEMAS[key]
            if name not in self.schemas:
                self.schemas[name] = self.writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self.channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self.schemas[name])
        return self.channels[topic]

    def write(self, topic: str, body: Any, t: float = 0.0) -> None:
        self.writer.add_message(channel_id=self.channel(topic), log_time=_ns(t),
                                publish_time=_ns(t),
                                data=json.dumps(body, separators=(",", ":")).encode())


def _color(r: float, g: float, b: float, a: float) -> Any:
    from foxglove_schemas_protobuf.Color_pb2 import Color

    return Color(r=r, g=g, b=b, a=a)


def _cube(box: Any, color: Any) -> Any:
    from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    c, s = box.center, box.size
    return CubePrimitive(
        pose=Pose(position=Vector3(x=c[0], y=c[1], z=c[2]),
                  orientation=Quaternion(x=0, y=0, z=0, w=1)),
        size=Vector3(x=s[0], y=s[1], z=s[2]), color=color)


def scene_update(plan: Plan, stamp_ns: int = 0) -> Any:
    """foxglove.SceneUpdate with the mission geometry and each drone's planned path (frame
    ``world``: mission ENU metres). Entities are stamped ``stamp_ns`` (the log time they are
    written at) and never expire (lifetime 0)."""
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    m = plan.mission
    entities = []

    def entity(eid: str, **kw: Any) -> SceneEntity:
        ent = SceneEntity(frame_id=FRAME_ID, id=eid, **kw)
        ent.timestamp.FromNanoseconds(max(0, int(stamp_ns)))
        return ent

    entities.append(entity("workspace", cubes=[_cube(m.world.workspace,
                                                     _color(0.5, 0.5, 0.5, 0.05))]))
    for o in m.obstacles:
        entities.append(entity(f"obstacle/{o.id}", cubes=[_cube(o, _color(0.4, 0.4, 0.45, 0.9))]))
    for t in m.targets:
        entities.append(entity(f"target/{t.id}", cubes=[_cube(t, _color(0.1, 0.4, 1.0, 0.15))]))
    for b in m.blades:
        for side in b.sides:
            entities.append(entity(f"blade/{side.id}",
                                   cubes=[_cube(side.coverage, _color(0.1, 0.8, 0.2, 0.15))]))
    for v in m.vehicles:
        entities.append(entity(f"home/{v.id}", cubes=[_cube(v.home, _color(0.9, 0.1, 0.9, 0.2))]))
    for i, (vid, traj) in enumerate(plan.trajectories.items()):
        r, g, b = PATH_PALETTE[i % len(PATH_PALETTE)]
        line = LinePrimitive(type=LinePrimitive.LINE_STRIP, thickness=0.04, scale_invariant=False,
                             points=[Point3(x=p[0], y=p[1], z=p[2]) for p in traj.p],
                             color=_color(r, g, b, 1.0))
        line.pose.orientation.w = 1.0
        entities.append(entity(f"path/{vid}", lines=[line]))
    return SceneUpdate(entities=entities)


# colour of each drone's path (and, in the flight's live view, of its trail), in plan order
PATH_PALETTE = [(1.0, 0.3, 0.1), (0.1, 0.7, 1.0), (1.0, 0.85, 0.1), (0.6, 0.2, 1.0),
                (0.2, 1.0, 0.5), (1.0, 0.4, 0.7)]


def _pose(p: np.ndarray, yaw: float, t: float, log_time_offset_ns: int = 0) -> Any:
    """foxglove.PoseInFrame of a planned sample at mission time ``t``, stamped t + offset."""
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    msg = PoseInFrame(frame_id=FRAME_ID)
    msg.timestamp.FromNanoseconds(_ns(t) + int(log_time_offset_ns))
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(c) for c in p)
    msg.pose.orientation.z = math.sin(yaw / 2)
    msg.pose.orientation.w = math.cos(yaw / 2)
    return msg


def write_plan_channels(writer: Any, plan: Plan, poses: bool = True,
                        log_time_offset_ns: int = 0) -> None:
    """Write the plan's channels (see module docstring) into an open ``mcap.writer.Writer``.

    Every log_time / publish_time (and header stamp) is shifted by ``log_time_offset_ns``: the
    plan's creation time in a plan file (:func:`plan_stamp_ns`), the flight's start wall time
    in a flight log, so that the plan lies inside the flight's timeline.
    """
    from mcap_protobuf.schema import register_schema

    offset = max(0, int(log_time_offset_ns))
    js = _JsonChannels(writer)

    def write_json(topic: str, body: Any) -> None:
        writer.add_message(channel_id=js.channel(topic), log_time=offset, publish_time=offset,
                           data=json.dumps(body, separators=(",", ":")).encode())

    write_json(MISSION_TOPIC, mission_to_dict(plan.mission))
    write_json(PLAN_TOPIC, plan_report(plan))
    for vid, traj in plan.trajectories.items():
        write_json(TRAJECTORY_PREFIX + vid, {
            "vehicle_id": vid, "t": traj.t.tolist(), "p": traj.p.tolist(),
            "v": traj.v.tolist(), "a": traj.a.tolist(), "yaw": traj.yaw.tolist()})
    scene = scene_update(plan, stamp_ns=offset)
    scene_schema = register_schema(writer, type(scene))
    scene_channel = writer.register_channel(topic=SCENE_TOPIC, message_encoding="protobuf",
                                            schema_id=scene_schema)
    writer.add_message(channel_id=scene_channel, log_time=offset, publish_time=offset,
                       data=scene.SerializeToString())
    if not poses:
        return
    pose_schema: int | None = None
    for vid, traj in plan.trajectories.items():
        for k in range(len(traj.t)):
            msg = _pose(traj.p[k], float(traj.yaw[k]), float(traj.t[k]), offset)
            if pose_schema is None:
                pose_schema = register_schema(writer, type(msg))
            if k == 0:
                channel = writer.register_channel(topic=POSE_PREFIX + vid,
                                                  message_encoding="protobuf",
                                                  schema_id=pose_schema)
            stamp = _ns(traj.t[k]) + offset
            writer.add_message(channel_id=channel, log_time=stamp, publish_time=stamp,
                               data=msg.SerializeToString())


def write_plan(plan: Plan, path: str | Path) -> Path:
    """Write ``plan`` to ``path`` atomically (temp file + rename); returns the path."""
    from mcap.writer import CompressionType, Writer

    path = Path(path)
    with atomic_open(path, "wb", mkdir=True) as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="stlfleet")
        write_plan_channels(writer, plan, log_time_offset_ns=plan_stamp_ns(plan))
        writer.finish()
    return path


def _visits(data: Iterable[dict[str, Any]]) -> list[TaskVisit]:
    return [TaskVisit(task_id=str(d["task_id"]), kind=str(d["kind"]), arrival=float(d["arrival"]),
                      start=float(d["start"]), end=float(d["end"]), side_id=d.get("side_id"))
            for d in data]


def plan_from_messages(messages: dict[str, Any], source: str = "<plan>") -> Plan:
    """Build a :class:`Plan` from decoded JSON bodies keyed by topic; validates everything."""
    for topic in (MISSION_TOPIC, PLAN_TOPIC):
        if topic not in messages:
            raise PlanFileError(f"{source}: not a plan file (no {topic} channel)")
    try:
        mission = mission_from_dict(messages[MISSION_TOPIC], f"{source}:{MISSION_TOPIC}")
    except MissionError as exc:
        raise PlanFileError(f"{source}: invalid embedded mission: {exc}") from None
    report = messages[PLAN_TOPIC]
    try:
        version = int(report["version"])
        if version > FORMAT_VERSION:
            raise PlanFileError(f"{source}: plan format version {version} is newer than "
                                f"{FORMAT_VERSION}")
        trajectories: dict[str, VehicleTrajectory] = {}
        for vid in report["vehicles"]:
            body = messages.get(TRAJECTORY_PREFIX + vid)
            if body is None:
                raise PlanFileError(f"{source}: no trajectory for vehicle {vid!r}")
            mission.vehicle(vid)
            traj = VehicleTrajectory(vid, body["t"], body["p"], body["v"], body["a"], body["yaw"])
            for name in ("t", "p", "v", "a", "yaw"):
                if not np.all(np.isfinite(getattr(traj, name))):
                    raise PlanFileError(f"{source}: trajectory {vid}: non-finite {name}")
            trajectories[vid] = traj
        robustness = report.get("robustness")
        plan = Plan(
            mission=mission,
            trajectories=trajectories,
            assignment={vid: _visits(v) for vid, v in report.get("assignment", {}).items()},
            feasible=bool(report["feasible"]),
            weighted=bool(report.get("weighted", False)),
            robustness=float("nan") if robustness is None else float(robustness),
            specs={k: float("nan") if v is None else float(v)
                   for k, v in report.get("specs", {}).items()},
            stats=dict(report.get("stats", {})),
            version=version,
        )
    except PlanFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise PlanFileError(f"{source}: malformed plan: {type(exc).__name__}: {exc}") from None
    return plan


def plan_from_mcap_reader(reader: Any, source: str = "<plan>") -> Plan:
    """Read the plan channels from an ``mcap.reader`` (``make_reader(stream)``)."""
    messages: dict[str, Any] = {}
    topics = [MISSION_TOPIC, PLAN_TOPIC]
    try:
        for _schema, channel, message in reader.iter_messages():
            topic = channel.topic
            if topic in topics or topic.startswith(TRAJECTORY_PREFIX):
                messages[topic] = json.loads(message.data)
    except PlanFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - mcap raises many kinds on a damaged file
        raise PlanFileError(f"{source}: not a readable MCAP plan ({type(exc).__name__}: "
                            f"{str(exc).splitlines()[0] if str(exc) else 'damaged'})") from None
    return plan_from_messages(messages, source)


def read_plan(path: str | Path) -> Plan:
    """Read and validate a plan file; :class:`PlanFileError` (one line) if it is not one."""
    from mcap.reader import make_reader

    path = Path(path)
    try:
        with path.open("rb") as stream:
            head = stream.read(8)
            if head != b"\x89MCAP0\r\n":
                raise PlanFileError(f"{path}: not an MCAP file")
            stream.seek(0)
            return plan_from_mcap_reader(make_reader(stream), str(path))
    except OSError as exc:
        raise PlanFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
