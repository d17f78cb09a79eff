"""Reading a faults file (``FaultSchedule.load``: file checks, YAML, the pydantic schema of
:mod:`sitl_mock.fault_schema`), once in a fresh process and then warm.

Prints, for ``--file`` (default ``scenarios/faults/gust.yaml``): the median wall time of the
first load in a fresh interpreter (the schema's import and model build included, as a mock
started with ``--faults`` pays it) over ``--fresh`` processes, and the median warm load over
``--repeat`` loads. ``--against FILE`` also times another version of ``sitl_mock/faults.py``
(e.g. the hand-written validation this one replaced, from an older checkout), interleaved run
by run so that both see the same load. Figures, not assertions:
``python bench/faults_bench.py [--against /old/checkout/sitl_mock/faults.py]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# the first load in a fresh process; SRC None: this checkout's sitl_mock.faults
FRESH = """
import importlib.util, sys, time
t0 = time.perf_counter()
src = sys.argv[2]
if src == "-":
    from sitl_mock.faults import FaultSchedule
else:
    spec = importlib.util.spec_from_file_location("other_faults", src)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["other_faults"] = mod
    spec.loader.exec_module(mod)
    FaultSchedule = mod.FaultSchedule
FaultSchedule.load(sys.argv[1])
print(time.perf_counter() - t0)
"""


def fresh_load(path: Path, src: str) -> float:
    """Seconds from importing the faults module to the first schedule, in a new process."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", FRESH, str(path), src], capture_output=True,
                         text=True, check=True, env=env, timeout=120).stdout
    return float(out)


def warm_load(path: Path, src: str, repeat: int) -> float:
    """Median seconds of one ``FaultSchedule.load`` once everything is imported."""
    import importlib.util

    if src == "-":
        from sitl_mock.faults import FaultSchedule
    else:
        spec = importlib.util.spec_from_file_location("other_faults_warm", src)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules["other_faults_warm"] = mod
        spec.loader.exec_module(mod)
        FaultSchedule = mod.FaultSchedule
    FaultSchedule.load(path)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        FaultSchedule.load(path)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", type=Path, default=ROOT / "scenarios" / "faults" / "gust.yaml")
    ap.add_argument("--fresh", type=int, default=7, help="fresh processes per version")
    ap.add_argument("--repeat", type=int, default=2000, help="warm loads per version")
    ap.add_argument("--against", metavar="FAULTS_PY", help="another sitl_mock/faults.py")
    a = ap.parse_args()
    versions = {"this": "-"}
    if a.against:
        versions["other"] = str(Path(a.against).resolve())
    fresh: dict[str, list[float]] = {k: [] for k in versions}
    for _ in range(a.fresh):
        for name, src in versions.items():
            fresh[name].append(fresh_load(a.file, src))
    print(f"{a.file.name}; load {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    for name, src in versions.items():
        warm = warm_load(a.file, src, a.repeat)
        print(f"{name:6s} first load in a fresh process {statistics.median(fresh[name]) * 1e3:7.1f}"
              f" ms (median of {a.fresh}); warm {warm * 1e6:7.1f} µs (median of {a.repeat})")


if __name__ == "__main__":
    main()
