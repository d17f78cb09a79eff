"""Measure the planner's peak memory per vehicle-sample (the figure behind
``planning.mission.PLANNER_BYTES_PER_VEHICLE_SAMPLE``).

Run: ``python tests/inputs/planner_memory.py [--max-iter 20]``. Each size is planned in a fresh
child process (``--init milp``, IPOPT capped at ``--max-iter`` iterations: the graph, the NLP
and IPOPT's first factorisation are built whatever the count, so the peak is reached), and the
child's peak RSS (``ru_maxrss``) is printed with the vehicles × samples of that size. The bytes
per vehicle-sample are the slope of a least-squares line through (vehicle-samples, peak RSS).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np

CHILD = r"""
import json, resource, sys, time
import yaml
from planning.mission import builtin_scenario, mission_from_dict
from planning.optimizer import OptimizerOptions, plan_mission
scenario, ts, horizon = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
max_iter = int(sys.argv[4])
data = yaml.safe_load(builtin_scenario(scenario).read_text())
data["timing"]["ts"] = ts
data["timing"]["horizon"] = horizon
mission = mission_from_dict(data, scenario)
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
plan = plan_mission(mission, options=OptimizerOptions(max_iter=max_iter), reuse=False)
print(json.dumps({"vehicles": len(mission.vehicles), "samples": mission.timing.steps + 1,
                  "import_rss_kb": base,
                  "peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "seconds": time.perf_counter() - t}))
"""

SIZES = [  # scenario, ts, horizon
    ("wind_turbine", 0.1, 13.0),
    ("wind_turbine", 0.05, 13.0),
    ("wind_turbine", 0.05, 26.0),
    ("wind_turbine", 0.025, 26.0),
    ("wind_turbine_full", 0.1, 40.0),
    ("wind_turbine_full", 0.05, 40.0),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-iter", type=int, default=20)
    args = parser.parse_args()
    rows = []
    for scenario, ts, horizon in SIZES:
        proc = subprocess.run([sys.executable, "-c", CHILD, scenario, str(ts), str(horizon),
                               str(args.max_iter)], capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"{scenario} ts={ts} T={horizon}: failed: {proc.stderr.strip()[-300:]}")
            continue
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        row["scenario"] = scenario
        rows.append(row)
        vs = row["vehicles"] * row["samples"]
        print(f"{scenario:18s} ts={ts:<6g} T={horizon:<5g} V×S={vs:6d}  peak RSS "
              f"{row['peak_rss_kb'] / 1024:7.1f} MiB (after imports "
              f"{row['import_rss_kb'] / 1024:6.1f} MiB)  {row['seconds']:6.1f} s", flush=True)
    if len(rows) >= 2:
        x = np.array([r["vehicles"] * r["samples"] for r in rows], float)
        y = np.array([r["peak_rss_kb"] * 1024.0 for r in rows])
        slope, intercept = np.polyfit(x, y, 1)
        per = y / x
        print(f"fit: peak ≈ {intercept / 2**20:.0f} MiB + {slope / 1024:.1f} KiB × V×S; "
              f"max peak/(V×S) {per.max() / 1024:.1f} KiB")


if __name__ == "__main__":
    main()
