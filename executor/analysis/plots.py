"""Figures of a flight (or a plan) like the paper's (Figs. 5–9), written as PNG files.

- ``scene.png``: the turbine's obstacles, target areas, blade extreme points, homes, and each
  drone's planned (dashed) and flown (solid) path in 3D;
- ``kinematics_<drone>.png``: position, velocity and acceleration per axis over time with the
  drone's bounds;
- ``mutual_distance.png``: ||p_d − p_m|| per pair with Γ_dis;
- ``blade_distance.png``: stand-off n·(p − s) during each sweep with the band Γ_bla ± ε;
- ``robustness.png``: the robustness signal of every sub-specification category over time
  (basic and, when the mission has weights, weighted on a second axis of its own).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from planning.mission import Box, Mission  # noqa: E402
from planning.trajectory import TaskVisit, VehicleTrajectory  # noqa: E402

COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
          "tab:pink", "tab:gray", "tab:olive", "tab:cyan"]


def _color(index: int) -> str:
    return COLORS[index % len(COLORS)]


def _box_faces(box: Box) -> list[list[tuple[float, float, float]]]:
    (x0, y0, z0), (x1, y1, z1) = box.min, box.max
    c = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0),
         (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    idx = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 3, 7, 4)]
    return [[c[i] for i in face] for face in idx]


def plot_scene(
    mission: Mission,
    flown: Mapping[str, VehicleTrajectory],
    planned: Mapping[str, VehicleTrajectory],
    path: Path,
    flown_label: str = "flown",
) -> Path:
    fig = plt.figure(figsize=(8, 8))
    ax = fig.add_subplot(projection="3d")
    for obstacle in mission.obstacles:
        ax.add_collection3d(Poly3DCollection(_box_faces(obstacle), facecolor="0.6", alpha=0.35,
                                             edgecolor="0.3", linewidth=0.4))
    from matplotlib.patches import Patch

    legend_extra = []
    if mission.obstacles:
        legend_extra.append(Patch(facecolor="0.6", alpha=0.35, edgecolor="0.3",
                                  label="obstacle"))
    for target in mission.targets:
        ax.add_collection3d(Poly3DCollection(_box_faces(target), facecolor="tab:blue",
                                             alpha=0.08, edgecolor="tab:blue", linewidth=0.4))
        ax.text(*target.center, target.id, color="tab:blue", fontsize=7)
    if mission.targets:
        legend_extra.append(Patch(facecolor="tab:blue", alpha=0.15, edgecolor="tab:blue",
                                  label="target area"))
    first_side = True
    for blade in mission.blades:
        for side in blade.sides:
            pts = np.array([side.leading_edge, side.rotor_shaft])
            ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], color="tab:green", s=25, marker="D",
                       label="blade extreme points" if first_side else None)
            first_side = False
    for i, vid in enumerate(mission.vehicle_ids):
        color = _color(i)
        home = mission.vehicle(vid).home
        ax.scatter(*home.center, color="magenta", s=30, marker="s",
                   label="home" if i == 0 else None)
        if vid in planned:
            p = planned[vid].p
            ax.plot(p[:, 0], p[:, 1], p[:, 2], "--", color=color, linewidth=1, alpha=0.8,
                    label=f"{vid} planned")
        if vid in flown:
            p = flown[vid].p
            ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=color, linewidth=1.6,
                    label=f"{vid} {flown_label}")
    ws = mission.world.workspace
    ax.set_xlim(ws.min[0], ws.max[0])
    ax.set_ylim(ws.min[1], ws.max[1])
    ax.set_zlim(ws.min[2], ws.max[2])
    ax.set_box_aspect(tuple(ws.size))
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title(f"{mission.name}: {'planned and ' if planned else ''}{flown_label} paths")
    handles, _labels = ax.get_legend_handles_labels()
    ax.legend(handles=handles + legend_extra, loc="upper left", fontsize=7)
    return _save(fig, path)


def plot_kinematics(
    mission: Mission,
    vehicle_id: str,
    flown: VehicleTrajectory | None,
    planned: VehicleTrajectory | None,
    path: Path,
) -> Path:
    vehicle = mission.vehicle(vehicle_id)
    fig, axes = plt.subplots(3, 3, figsize=(11, 7), sharex=True)
    names = ("position [m]", "velocity [m/s]", "acceleration [m/s²]")
    bounds = (None, vehicle.limits.velocity, vehicle.limits.acceleration)
    for row, (name, bound) in enumerate(zip(names, bounds, strict=True)):
        for j, axis_name in enumerate("xyz"):
            ax = axes[row, j]
            for traj, style, label in ((planned, "--", "planned"), (flown, "-", "flown")):
                if traj is None or len(traj.t) == 0:
                    continue
                series = (traj.p, traj.v, traj.a)[row][:, j]
                ax.plot(traj.t, series, style, linewidth=1, label=label)
            if bound is not None:
                ax.axhline(bound.max[j], color="k", linestyle=":", linewidth=0.8)
                ax.axhline(bound.min[j], color="k", linestyle=":", linewidth=0.8)
            ax.set_title(f"{axis_name} {name}", fontsize=8)
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("mission time [s]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{vehicle_id}: kinematics and bounds")
    return _save(fig, path)


def plot_mutual_distances(
    mission: Mission, tracks: Mapping[str, VehicleTrajectory], path: Path
) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, (a, b) in enumerate(itertools.combinations(sorted(tracks), 2)):
        n = min(len(tracks[a].t), len(tracks[b].t))
        d = np.linalg.norm(tracks[a].p[:n] - tracks[b].p[:n], axis=1)
        ax.plot(tracks[a].t[:n], d, color=_color(i), label=f"{a}–{b}")
    ax.axhline(mission.safety.separation, color="r", linestyle="--", label="Γ_dis")
    ax.set_xlabel("mission time [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title("mutual distances")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_blade_distance(
    mission: Mission,
    tracks: Mapping[str, VehicleTrajectory],
    assignment: Mapping[str, list[TaskVisit]],
    path: Path,
) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4))
    sides = {(b.id, s.id): (b, s) for b in mission.blades for s in b.sides}
    band = None
    for vid, visits in sorted(assignment.items()):
        track = tracks.get(vid)
        if track is None:
            continue
        for visit in visits:
            if visit.kind != "blade" or visit.side_id is None:
                continue
            blade, side = sides[(visit.task_id, visit.side_id)]
            band = blade.band
            d = (track.p - np.asarray(side.surface_point)) @ np.asarray(side.normal)
            ax.plot(track.t, d, linewidth=0.6, alpha=0.4)
            sel = (track.t >= visit.start) & (track.t <= visit.end)
            ax.plot(track.t[sel], d[sel], linewidth=2, label=f"{vid} {side.id}")
    if band is not None:
        ax.axhspan(band[0], band[1], color="tab:green", alpha=0.12, label="Γ_bla ± ε")
        ax.set_ylim(band[0] - 2, band[1] + 2)
    ax.set_xlabel("mission time [s]")
    ax.set_ylabel("distance to blade surface [m]")
    ax.set_title("blade stand-off during sweeps (bold)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_robustness_profiles(
    times: np.ndarray, profiles: Mapping[str, np.ndarray], path: Path, title: str
) -> Path:
    """One curve per category; the weighted ones (``"… (weighted)"``) on a second axis below,
    since weight × metres is not metres (same colour per category on both)."""
    basic = {k: v for k, v in profiles.items() if not k.endswith(" (weighted)")}
    weighted = {k: v for k, v in profiles.items() if k.endswith(" (weighted)")}
    rows = 2 if weighted else 1
    fig, axes = plt.subplots(rows, 1, figsize=(8, 4 * rows), sharex=True, squeeze=False)
    colors = {name: _color(i) for i, name in enumerate(basic)}
    for ax, group, unit in ((axes[0, 0], basic, "robustness [m]"),
                            *(((axes[1, 0], weighted, "weighted robustness [weight·m]"),)
                              if weighted else ())):
        for i, (name, rho) in enumerate(group.items()):
            base = name.removesuffix(" (weighted)")
            ax.plot(times[: len(rho)], rho, color=colors.get(base, _color(i)), label=name)
        ax.axhline(0.0, color="k", linewidth=0.8)
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("mission time [s]")
    axes[0, 0].set_title(title)
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
