"""Rendering of an :class:`executor.analysis.analysis.Analysis`: terminal (rich), PNG figures,
HTML page."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from executor.analysis import plots
from executor.analysis.analysis import Analysis
from executor.analysis.estimator import describe_reset, grouped
from planning.specs import MissionSpec


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None or not np.isfinite(value):
        return "–"
    return f"{value:.{digits}f}"


def _title(text: str) -> str:
    """A table title or column name shown as written (units in brackets are not markup)."""
    return escape(text)


def _verdict(analysis: Analysis) -> str:
    """The verdict line's head, as :mod:`executor.analysis.verdict` words it after a flight."""
    horizon = analysis.mission.horizon
    if analysis.interrupted_at is not None:
        return (f"INTERRUPTED at t = {analysis.interrupted_at:.2f} s of {horizon:.2f} s: "
                f"evaluated up to t = {analysis.horizon_flown:.2f} s (the rest was the "
                f"landing the interrupt asked for)")
    if analysis.truncated:
        return (f"TRUNCATED after {analysis.horizon_flown:.2f} s of {horizon:.2f} s: "
                f"verdict on the part flown")
    return "SATISFIED" if analysis.satisfied else "VIOLATED"


def _verdict_color(analysis: Analysis) -> str:
    if analysis.truncated or analysis.interrupted_at is not None:
        return "yellow"
    return "green" if analysis.satisfied else "red"


def tables(analysis: Analysis) -> list[Table]:
    """The report as rich tables (also used for the HTML page). One function that reads as
    the report does, table after table, so that the order on screen is the order here."""
    out: list[Table] = []
    specs = Table(title=_title("STL robustness per sub-specification (exact, metres)"))
    for col in ("spec", "flown" if analysis.kind == "flight" else "plan", "worst at [s]",
                "drone", "planned"):
        specs.add_column(escape(col), justify="right" if col != "spec" else "left")
    for s in analysis.specs:
        style = "green" if s.flown > 0 else "red"
        specs.add_row(s.name, f"[{style}]{_fmt(s.flown)}[/]", _fmt(s.worst_time, 2),
                      s.vehicle or "–", _fmt(s.planned))
    out.append(specs)

    tasks = Table(title=_title("Task service (the first drone to stay its dwell / sweep time "
                               "on the grid: planning.task_service)"))
    for col in ("task", "side", "drone", "start [s]", "served at [s]", "stay [s]",
                "required [s]", "done"):
        tasks.add_column(escape(col))
    for t in analysis.tasks:
        tasks.add_row(t.task_id, t.side_id or "–", t.vehicle or "–", _fmt(t.start, 2),
                      _fmt(t.done_at, 2), _fmt(t.duration, 2), _fmt(t.required, 2),
                      "[green]yes[/]" if t.done else "[red]no[/]")
    out.append(tasks)

    safety = Table(title=_title("Safety"))
    for col in ("check", "what", "min", "at [s]", "bound", "ok"):
        safety.add_column(escape(col))
    for p in analysis.safety.pairs:
        safety.add_row("mutual distance", "–".join(p.vehicles), _fmt(p.minimum), _fmt(p.time, 2),
                       f"≥ {p.threshold}", _ok(p.ok))
    worst: dict[str, tuple[float, str, float]] = {}
    for c in analysis.safety.clearances:
        if c.vehicle_id not in worst or c.minimum < worst[c.vehicle_id][0]:
            worst[c.vehicle_id] = (c.minimum, c.obstacle_id, c.time)
    for vid, (minimum, obstacle, time) in sorted(worst.items()):
        safety.add_row("obstacle clearance", f"{vid} / {obstacle}", _fmt(minimum), _fmt(time, 2),
                       "> 0", _ok(minimum > 0))
    for s in analysis.safety.sweeps:
        safety.add_row("blade stand-off", f"{s.vehicle_id} {s.side_id}",
                       f"{_fmt(s.minimum)}…{_fmt(s.maximum)}",
                       f"{s.start:.2f}–{s.end:.2f}" + (" flown" if s.window == "flown" else ""),
                       f"({s.band[0]}, {s.band[1]})", _ok(s.ok))
    out.append(safety)

    if analysis.kind == "flight":
        sets = [("the plan", analysis.safety.tracking)]
        if analysis.setpoints_differ and analysis.safety.tracking_setpoints:
            sets.append(("the setpoints streamed (splices, lead)",
                         analysis.safety.tracking_setpoints))
        for what, rows in sets:
            if not rows:
                continue
            tracking = Table(title=_title(
                f"Tracking: flown against {what} — error [m] (on the vehicle's clock where the log "
                "has its ATTITUDE), best-fit lag [s] (by arrival), heading error "
                "ψ [°] (ψ by veh.: timed by the vehicle's clock, ATTITUDE time_boot_ms; arr.: "
                "by arrival; by arrival in brackets), times [s]"))
            for col in ("drone", "median", "max", "at", "RMS", "lag", "ψ median", "ψ max",
                        "at", "ψ by"):
                tracking.add_column(escape(col), justify="right" if col != "drone" else "left")
            for tr in rows:
                tracking.add_row(tr.vehicle_id, _fmt(tr.median, 2), _fmt(tr.maximum, 2),
                                 _fmt(tr.time_of_max, 2), _fmt(tr.rms, 2), _fmt(tr.lag, 2),
                                 _heading(tr.heading_median_deg, tr.heading_arrival_median_deg),
                                 _heading(tr.heading_max_deg, tr.heading_arrival_max_deg),
                                 _fmt(tr.heading_time_of_max, 2),
                                 "veh." if tr.heading_clock == "vehicle" else "arr.")
            out.append(tracking)
        estimator = _estimator_table(analysis)
        if estimator is not None:
            out.append(estimator)
        if analysis.drag:
            out.append(_drag_table(analysis))

    method = next((u.accel_method for u in analysis.safety.limits
                   if u.accel_method != "planned"), None)
    limits = Table(title=_title(
        "Limits per axis: min..max against the bounds (v [m/s], a [m/s²]; ok within a tolerance "
        "for catching up the tracking error, see --json)"
        + (f"; flown a: {method}" if method else "")))
    for col in ("drone", "", "x", "y", "z", "bounds x / y / z", "use", "ok"):
        limits.add_column(escape(col), justify="left" if col in ("drone", "") else "right")
    for u in analysis.safety.limits:
        for name, lo_v, hi_v, lo, hi, tol, use in (
                ("v", u.speed_min, u.speed_max, u.speed_lo, u.speed_hi, u.speed_tolerance,
                 u.speed_use),
                ("a", u.accel_min, u.accel_max, u.accel_lo, u.accel_hi, u.accel_tolerance,
                 u.accel_use)):
            axes = [f"{a:.2f}..{b:.2f}" for a, b in zip(lo_v, hi_v, strict=True)]
            bounds = " / ".join(f"±{d:g}" if c == -d else f"{c:g}..{d:g}"
                                for c, d in zip(lo, hi, strict=True))
            ok_axes = all(a >= c - e and b <= d + e
                          for a, b, c, d, e in zip(lo_v, hi_v, lo, hi, tol, strict=True))
            limits.add_row(u.vehicle_id if name == "v" else "", name, *axes, bounds,
                           f"{100 * use:.0f} %", _ok(ok_axes))
    out.append(limits)

    if analysis.kind == "flight":
        events = Table(title=_title("Replans, losses, failsafes, links"))
        for col in ("t [s]", "drone", "what", "details"):
            events.add_column(escape(col))
        for r in analysis.replans:
            events.add_row(_fmt(r.t, 2), r.vehicle or "–", "replan",
                           f"deviation {_fmt(r.trigger_deviation, 2)} m, latency "
                           f"{_fmt(None if r.latency is None else 1000 * r.latency, 0)} ms, "
                           f"{r.result}, ρ {_fmt(r.robustness)}")
        for loss in analysis.losses:
            events.add_row(_fmt(loss.get("t"), 2), str(loss.get("vehicle")), "lost",
                           str(loss.get("text", "")))
        for f in analysis.failsafes:
            events.add_row(_fmt(f.get("t"), 2), str(f.get("vehicle")), str(f.get("kind")),
                           str(f.get("text", "")))
        for link in analysis.links:
            events.add_row("–", link.vehicle_id, "link",
                           f"loss {_fmt(link.loss_pct, 1)} %, latency "
                           f"{_fmt(link.latency_ms, 1)} ms, worst heartbeat age "
                           f"{_fmt(link.max_heartbeat_age, 2)} s")
        out.append(events)
    return out


def _heading(value: float | None, by_arrival: float | None) -> str:
    return _fmt(value, 1) + ("" if by_arrival is None else f" ({_fmt(by_arrival, 1)})")


def _estimator_table(analysis: Analysis) -> Table | None:
    """Estimator resets, the height estimate against the rangefinder, ground contacts and
    the figures they explain (:mod:`executor.analysis.estimator`); None when there are none."""
    est = analysis.estimator
    if est is None or not (est.resets or est.heights or est.contacts or est.velocities
                           or analysis.causes):
        return None
    table = Table(title=_title("The vehicles' estimators: resets, height estimate − "
                               "rangefinder [m], velocity estimate − GNSS, ground contacts, "
                               "and what they explain"))
    for col in ("t [s]", "drone", "what", "details"):
        table.add_column(escape(col))
    for r in est.resets:
        table.add_row(_fmt(r.t, 2), r.vehicle_id, "reset", escape(describe_reset(r)))
    for h in est.heights:
        table.add_row("–", h.vehicle_id, "height",
                      f"estimate − range {h.error_min:+.2f}…{h.error_max:+.2f} m "
                      f"({h.samples} readings)")
    for v in est.velocities:
        table.add_row("–", v.vehicle_id, "velocity",
                      f"|estimate − GNSS| {v.error_median:.2f} m/s median, {v.error_max:.2f} max "
                      f"({v.samples} samples)")
    for c, figures in grouped(analysis.causes):
        table.add_row(_fmt(c.cause_t, 2), c.vehicle_id, f"[bold]{escape(c.cause)}[/]",
                      escape(f"{c.text}; explains: {', '.join(figures)}"))
    return table


def _drag_table(analysis: Analysis) -> Table:
    """The flight's drag feed-forward estimate per drone (k, the residual lag it measured)
    next to the best-fit lag of the flown path behind the plan (this analysis's own)."""
    fit = {t.vehicle_id: t.lag for t in analysis.safety.tracking}
    table = Table(title=_title(
        "Drag feed-forward a + k·v: the flight's k [1/s] and residual lag [s], next to the "
        "best-fit lag behind the plan [s]"))
    for col in ("drone", "k start", "k final", "updates", "lag last", "lag median",
                "best-fit lag"):
        table.add_column(escape(col), justify="right" if col != "drone" else "left")
    for d in analysis.drag:
        table.add_row(d.vehicle_id, _fmt(d.k_initial, 2), _fmt(d.k_final, 2), str(d.samples),
                      _fmt(d.lag_final, 2), _fmt(d.lag_median, 2),
                      _fmt(fit.get(d.vehicle_id), 2))
    return table


def _ok(flag: bool) -> str:
    return "[green]ok[/]" if flag else "[red]VIOLATED[/]"


def print_report(analysis: Analysis, console: Console | None = None) -> None:
    console = console or Console()
    verdict = _verdict(analysis)
    color = _verdict_color(analysis)
    # one line, never wrapped (scripts grep it), the path shown as written (not markup)
    console.print(f"[bold]{analysis.kind} {escape(analysis.source)}[/] — mission "
                  f"[bold]{escape(analysis.mission.name)}[/]: [bold {color}]{verdict}[/]",
                  soft_wrap=True)
    so_far = " so far" if analysis.interrupted_at is not None else ""
    line = f"robustness{so_far} ρ = {_fmt(analysis.robustness)} m"
    if analysis.planned_robustness is not None and analysis.kind == "flight":
        line += f" (planned {_fmt(analysis.planned_robustness)})"
    line += f", smooth ρ̃ = {_fmt(analysis.smooth_robustness)}"
    if analysis.planned_smooth_robustness is not None and analysis.kind == "flight":
        line += f" (planned {_fmt(analysis.planned_smooth_robustness)})"
    if analysis.weighted_robustness is not None:
        line += f", weighted ^wρ = {_fmt(analysis.weighted_robustness)}"
    console.print(line)
    note = analysis.slip_note()
    if analysis.refusals:
        shown = "; ".join(analysis.refusals[:4]) + (
            f" and {len(analysis.refusals) - 4} more" if len(analysis.refusals) > 4 else "")
        console.print(f"[bold red]fly would refuse this plan[/]: {escape(shown)}",
                      soft_wrap=True)
    if note:
        console.print(f"[bold red]{escape(note)}[/]", soft_wrap=True)
    failing = {sp.name for sp in analysis.specs if not sp.satisfied}
    for c, figures in grouped(analysis.causes):
        if failing.intersection(figures):
            console.print(f"[bold]cause[/]: {escape(c.vehicle_id)} {escape(c.cause)} — "
                          f"{escape(c.text)}; explains {escape(', '.join(figures))}",
                          soft_wrap=True)
    sep = analysis.landing_separation
    if sep is not None and sep.get("min_m") is not None:
        closest = min(sep.get("pairs") or [{}], key=lambda r: r.get("min_m", float("inf")))
        where = (f" ({closest.get('a')}–{closest.get('b')}"
                 + (f" at t = {closest['t']:.2f} s" if closest.get("t") is not None else "")
                 + ")") if closest.get("a") else ""
        style = "green" if sep.get("ok") else "bold red"
        console.print(f"landing: least separation [{style}]{sep['min_m']:.2f} m[/]{where} "
                      f"against Γ_dis {sep.get('separation'):g} m: "
                      f"[{style}]{'ok' if sep.get('ok') else 'closer than Γ_dis'}[/]")
    for table in tables(analysis):
        console.print(table)


def write_plots(analysis: Analysis, directory: Path) -> list[Path]:
    """Every figure of :mod:`executor.analysis.plots` for this analysis."""
    mission = analysis.mission
    directory.mkdir(parents=True, exist_ok=True)
    is_plan = analysis.kind == "plan"
    planned = {} if is_plan else analysis.planned
    written = [plots.plot_scene(mission, analysis.flown, planned, directory / "scene.png",
                                flown_label="planned" if is_plan else "flown")]
    for vid in mission.vehicle_ids:
        if vid in analysis.flown or vid in analysis.planned:
            written.append(plots.plot_kinematics(
                mission, vid, analysis.flown.get(vid), planned.get(vid),
                directory / f"kinematics_{vid}.png"))
    written.append(plots.plot_mutual_distances(mission, analysis.flown,
                                               directory / "mutual_distance.png"))
    if mission.blades:
        written.append(plots.plot_blade_distance(mission, analysis.flown, analysis.assignment,
                                                 directory / "blade_distance.png"))
    times, profiles = robustness_profiles(analysis)
    if profiles:
        written.append(plots.plot_robustness_profiles(
            times, profiles, directory / "robustness.png",
            "robustness of every specification over time (inside its temporal operator)"))
    return written


def robustness_profiles(analysis: Analysis) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """ρ(t_k) of every sub-specification's body (inside its □ or ◇), the minimum per category
    (``ws``, ``obs``, ``dis``, ``tr``, ``bla``, ``hm``: a failing home hold is on it too); with
    mission weights, the weighted signals too, keyed ``"<cat> (weighted)"`` (the paper's Fig. 9
    basic vs weighted; plotted on their own axis, their unit is the weight's times metres)."""
    from planning.specs import CATEGORIES
    from planning.stl.exact import ExactEvaluator

    mission = analysis.mission
    n = min((len(tr.t) for tr in analysis.flown.values()), default=0)
    if n < 2:
        return np.zeros(0), {}
    vehicles = [v for v in mission.vehicle_ids if v in analysis.flown]
    spec = MissionSpec.build(mission, vehicles=vehicles, horizon=(n - 1) * mission.ts)
    positions = {vid: analysis.flown[vid].p[:n] for vid in vehicles}
    signals = spec.signals(positions)
    profiles: dict[str, np.ndarray] = {}
    weight_sets = [(False, "")]
    if mission.weights is not None:
        weight_sets.append((True, " (weighted)"))
    for weighted, suffix in weight_sets:
        evaluator = ExactEvaluator(signals, weighted)
        for category in CATEGORIES:
            members = spec.category(category)
            if not members:
                continue
            inner = [getattr(s.formula, "child", s.formula) for s in members]
            values = np.min([evaluator.values(f, 0, n - 1) for f in inner], axis=0)
            if weighted:
                values = values * getattr(mission.weights, category, 1.0)
            profiles[f"{category}{suffix}"] = values
    return np.arange(n) * mission.ts, profiles


def write_html(analysis: Analysis, path: Path, figures: list[Path]) -> Path:
    """One self-contained page: verdict, tables (as text), and the figures inlined."""
    console = Console(record=True, width=140, file=io.StringIO())
    print_report(analysis, console)
    body = console.export_html(inline_styles=True, code_format="<pre>{code}</pre>")
    images = []
    for fig in figures:
        data = base64.b64encode(fig.read_bytes()).decode()
        images.append(f'<figure><img alt="{html.escape(fig.stem)}" '
                      f'src="data:image/png;base64,{data}"><figcaption>{html.escape(fig.stem)}'
                      f"</figcaption></figure>")
    page = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'>"
        f"<title>stlfleet report — {html.escape(analysis.mission.name)}</title>"
        "<style>body{font-family:sans-serif;margin:2em}img{max-width:100%}"
        "figure{display:inline-block;width:48%;margin:0.5%}</style></head><body>"
        f"<h1>{html.escape(analysis.mission.name)}: {html.escape(_verdict(analysis))}</h1>"
        f"{body}{''.join(images)}</body></html>"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(page)
    tmp.replace(path)
    return path


__all__ = ["print_report", "write_plots", "write_html", "tables", "robustness_profiles"]
