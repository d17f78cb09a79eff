"""The Foxglove layout shipped in ``docs/foxglove-layout.json`` (built with ``foxglove.layouts``
of the foxglove-sdk, so the panel configuration keys are the SDK's own).

Panels: a 3D panel (frame ``world``: the plan's scene ``/stlfleet/scene`` — workspace,
obstacles, targets, blade bands, homes, planned paths — the flown trails and replanned segments
``/flight/scene`` and each drone's pose), plots of the tracking error, the heading error, the
robustness so far per category, the drag feed-forward estimate k and its residual lag per
drone (``/vehicles/<id>/drag``) and altitude setpoint vs flown, the mode / armed state
transitions, the task table and the event log (``/events``). Every topic it uses is published
live by :mod:`executor.live` and written into every flight log (tested).

The per-drone series are for the vehicle ids given (default: the wind-turbine scenario's
uav1..uav3); regenerate for other ids::

    python -m executor.live.layout uav1 uav2 uav3 uav4 > my-layout.json
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

DEFAULT_VEHICLES = ("uav1", "uav2", "uav3")
LAYOUT_PATH = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"
COLORS = ["#ff4d1a", "#1ab3ff", "#ffd91a", "#9933ff", "#33ff80", "#ff66b3"]  # plan_io palette


def build_layout(vehicle_ids: Sequence[str] = DEFAULT_VEHICLES) -> Any:
    """The layout (a ``foxglove.layouts.Layout``) for these vehicle ids."""
    import foxglove.layouts as fl

    def color(i: int) -> str:
        return COLORS[i % len(COLORS)]

    topics: dict[str, Any] = {
        "/stlfleet/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/flight/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
    }
    for i, vid in enumerate(vehicle_ids):
        topics[f"/vehicles/{vid}/pose"] = fl.BaseRendererPoseTopicSettings(
            visible=True, type="arrow", arrow_scale=(1.0, 0.3, 0.3), color=color(i))
    scene = fl.ThreeDeePanel(title="mission (ENU, frame world)", config=fl.ThreeDeeConfig(
        follow_tf="world", fixed_frame="world", follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=45.0, perspective=True, phi=55.0,
                                            theta_offset=-30.0, target=(0.0, 0.0, 4.0)),
        layers={"grid": fl.BaseRendererGridLayerSettings(
            visible=True, layer_id="foxglove.Grid", frame_id="world", size=40.0,
            divisions=40.0)},
        topics=topics))

    def plot(title: str, series: list[tuple[str, str, str]], y_label: str,
             right: set[str] | None = None, right_label: str | None = None) -> Any:
        """A plot panel; series whose value is in ``right`` go dashed on the right axis."""
        right = right or set()
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=value, label=label, color=c,
                                 timestamp_method="receiveTime",
                                 **({"use_right_y_axis": True, "line_style": "dashed"}
                                    if value in right else {}))
                   for value, label, c in series],
            show_legend=True, legend_display="floating", y_axis_label=y_label,
            is_synced=True,
            **({"right_y_axis": fl.PlotRightAxis(label=right_label)} if right else {})))

    tracking = plot("tracking error ||p - p*|| [m]",
                    [(f"/vehicles/{vid}/tracking.error", vid, color(i))
                     for i, vid in enumerate(vehicle_ids)], "m")
    heading = plot("heading error [deg]",
                   [(f"/vehicles/{vid}/tracking.heading_error_deg", vid, color(i))
                    for i, vid in enumerate(vehicle_ids)], "deg")
    robustness = plot("robustness so far per specification [m] (> 0: satisfied)",
                      [(f"/flight/robustness.{cat}", cat, c) for cat, c in (
                          ("overall", "#ffffff"), ("ws", "#888888"), ("obs", "#ff4d1a"),
                          ("dis", "#ffd91a"), ("tr", "#1ab3ff"), ("bla", "#33ff80"),
                          ("hm", "#ff66b3"))], "m")
    altitude = plot("altitude z: setpoint vs flown [m]",
                    [s for i, vid in enumerate(vehicle_ids) for s in (
                        (f"/vehicles/{vid}/setpoint.p[2]", f"{vid} setpoint", color(i)),
                        (f"/vehicles/{vid}/state.position[2]", f"{vid} flown", color(i)))],
                    "m")
    drag = plot("drag feed-forward: k [1/s] (solid), residual lag [s] (dashed, right)",
                [s for i, vid in enumerate(vehicle_ids) for s in (
                    (f"/vehicles/{vid}/drag.k", f"{vid} k", color(i)),
                    (f"/vehicles/{vid}/drag.lag", f"{vid} lag", color(i)))],
                "1/s", right={f"/vehicles/{vid}/drag.lag" for vid in vehicle_ids},
                right_label="s")
    states = fl.StateTransitionsPanel(title="mode and arming", config=fl.StateTransitionsConfig(
        paths=[s for vid in vehicle_ids for s in (
            fl.StateTransitionsSeries(value=f"/vehicles/{vid}/state.mode", label=f"{vid} mode",
                                      timestamp_method="receiveTime"),
            fl.StateTransitionsSeries(value=f"/vehicles/{vid}/state.armed",
                                      label=f"{vid} armed", timestamp_method="receiveTime"))],
        is_synced=True, show_points=False))
    tasks = fl.RawMessagesPanel(title="tasks served",
                                config=fl.RawMessagesConfig(topic_path="/flight/tasks"))
    events = fl.LogPanel(title="events", config=fl.LogConfig(
        topic_to_render="/events", show_level=True, show_name=True, show_time=True))

    def split(direction: str, *items: tuple[float, Any]) -> Any:
        return fl.SplitContainer(direction=direction, items=[
            fl.SplitItem(proportion=p, content=c) for p, c in items])

    right = split("column", (1, tracking), (1, robustness), (1, heading), (1, drag),
                  (1, altitude))
    bottom = split("row", (2, states), (1, tasks), (2, events))
    return fl.Layout(content=split("column", (3, split("row", (3, scene), (2, right))),
                                   (1, bottom)))


def layout_json(vehicle_ids: Sequence[str] = DEFAULT_VEHICLES) -> str:
    """The layout as pretty-printed JSON (what ``docs/foxglove-layout.json`` holds)."""
    return json.dumps(json.loads(build_layout(vehicle_ids).to_json()), indent=2) + "\n"


_TOPIC_KEYS = ("value", "topicToRender", "topicPath")


def layout_topics(layout: Any) -> set[str]:
    """Every topic a layout's panels use (3D topic settings, plot / state series message paths,
    log and raw-message topics), from its JSON (a dict or a string)."""
    data = json.loads(layout) if isinstance(layout, str) else layout
    found: set[str] = set()

    def path_topic(path: str) -> str | None:
        m = re.match(r"^(/[A-Za-z0-9_\-/]+?)(?:\.|\[|\{|$)", path.strip())
        return m.group(1) if m else None

    def walk(node: Any, parent_key: str | None = None) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if parent_key == "topics" and key.startswith("/"):
                    found.add(key)
                if key in _TOPIC_KEYS and isinstance(value, str):
                    topic = path_topic(value)
                    if topic:
                        found.add(topic)
                walk(value, key)
        elif isinstance(node, list):
            for item in node:
                walk(item, parent_key)

    walk(data)
    return found


def main(argv: Iterable[str] | None = None) -> int:
    ids = list(argv if argv is not None else sys.argv[1:]) or list(DEFAULT_VEHICLES)
    sys.stdout.write(layout_json(ids))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
