"""The conformance bench's tables and summary (:mod:`conformance`): one row per run with
the verdict, ρ, failing specifications, tracking, best-fit lag, heading (as received and by
the vehicle's clock), replans (method, slack before the splice deadline, late), exit code, end
states from the autopilots' own telemetry."""

from __future__ import annotations

from typing import Any

from conformance_px4 import describe_replans
from rich.table import Table
from vehicle_clock import arrival_heading


def _f(v: Any, fmt: str = "{:+.3f}") -> str:
    return "–" if v is None else fmt.format(v)


def table(flavour: str, runs: list[Any]) -> Table:
    t = Table(title=f"{flavour}: the built-in plan on real SITL", show_lines=False)
    for col in ("run", "verdict", "ρ", "failing", "track med/max m", "lag s", "heading med/max °",
                "by vehicle clock °", "replans", "exit", "end states", "s"):
        t.add_column(col)
    for r in runs:
        rep = r.report or {}
        vehicles = rep.get("vehicles", {})
        track = "/".join(_f(max((v.get(k) or 0) for v in vehicles.values()), "{:.2f}")
                         for k in ("tracking_median", "tracking_max")) if vehicles else "–"
        lags = [v["lag_best_fit"] for v in vehicles.values() if v.get("lag_best_fit") is not None]
        lag = f"{min(lags):+.2f}…{max(lags):+.2f}" if lags else "–"
        head = "/".join(_f(max((arrival_heading(v, k) or 0) for v in vehicles.values()), "{:.0f}")
                        for k in ("heading_median_deg", "heading_max_deg")) if vehicles else "–"
        clock = "/".join(_f(max(v[k] for v in r.clock.values()), "{:.0f}") for k in
                         ("heading_median_deg", "heading_max_deg")) if r.clock else "–"
        failing = ", ".join(n for n, s in rep.get("specs", {}).items()
                            if s.get("flown") is not None and s["flown"] <= 0) or "–"
        slipped = f", {r.slips} slipped" if r.slips else ""
        replans = describe_replans(r.replans) + slipped
        ends = " ".join(f"{vid}:{e.short()}" for vid, e in r.ends.items())
        t.add_row(r.kind, rep.get("verdict", r.note[:40] or "–"), _f(rep.get("robustness")),
                  failing, track, lag, head, clock, replans, str(r.code), ends,
                  f"{r.seconds:.0f}")
    return t


def summary(flavour: str, runs: list[Any]) -> dict[str, Any]:
    normal = [r for r in runs if r.kind.startswith("flight")]
    sat = sum(1 for r in normal if (r.report or {}).get("verdict") == "SATISFIED")
    heads = [v for r in normal for v in (r.report or {}).get("vehicles", {}).values()]
    med = [x for h in heads if (x := arrival_heading(h, "heading_median_deg")) is not None]
    mx = [x for h in heads if (x := arrival_heading(h, "heading_max_deg")) is not None]
    clock = [v for r in normal for v in r.clock.values()]
    return {"flavour": flavour, "satisfied": sat, "flights": len(normal),
            "heading_median_deg_max": max(med) if med else None,
            "heading_max_deg_max": max(mx) if mx else None,
            "clock_heading_median_deg_max": max((c["heading_median_deg"] for c in clock),
                                                default=None),
            "clock_heading_max_deg_max": max((c["heading_max_deg"] for c in clock), default=None),
            "all_end_states_safe": all(r.all_safe for r in runs if r.kind != "gate"),
            "runs": [{"kind": r.kind, "exit": r.code, "seconds": r.seconds, "note": r.note,
                      "verdict": (r.report or {}).get("verdict"),
                      "robustness": (r.report or {}).get("robustness"),
                      "replans": len(r.replans),
                      "late": sum(1 for x in r.replans if x.late),
                      "replan_methods": [x.method for x in r.replans],
                      "replan_slack_s": [x.slack for x in r.replans],
                      "slipped": r.slips,
                      "ends": {k: e.short() for k, e in r.ends.items()}} for r in runs]}
