"""Decoding bus status messages (``VehicleStatus.from_json``: payload checks, ``json.loads``,
field validation by pydantic) against the parts it is made of.

Prints the median over ``--repeat`` runs of decoding ``--count`` status payloads as the bus
publishes them, per message: the payload checks alone (size, UTF-8, depth), plus
``json.loads``, and the whole decode. The field validation costs the difference. Run:
``python bench/bus_decode_bench.py`` (figures, not assertions). ``--against FILE`` also
times another version of ``executor/bus/messages.py`` (e.g. the hand-written reader this one
replaced, from an older checkout), interleaved run by run so that both see the same load.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

from executor.bus.messages import (
    Battery,
    LinkHealth,
    Progress,
    VehicleStatus,
    check_payload,
)


def _payloads(n: int) -> list[bytes]:
    out = []
    for k in range(n):
        s = VehicleStatus(
            vehicle=f"uav{k % 3 + 1}", t_mission=0.05 * k, position=(1.0 + k * 1e-3, -2.5, 3.25),
            velocity=(0.51, -0.02, 0.003), mode="OFFBOARD", armed=True, yaw=1.234,
            battery=Battery(15.9, 3.2, 87.5), link=LinkHealth(0.12, 0.0, 0.004, True),
            progress=Progress(2, 3, "t4", "t7"), plan_version=1, landed="IN_AIR",
            wall_time=1.7e9 + k * 0.05, mission="wind_turbine", seq=k, station="ground-1",
            session="0123456789abcdef")
        text = s.to_json()
        out.append((text[:-1] + ',"auth":"' + "0" * 32 + '"}').encode())
    return out


def _time(fn: Callable[[bytes], Any], payloads: list[bytes], repeat: int) -> float:
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for raw in payloads:
            fn(raw)
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs) / len(payloads)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=10_000)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--against", metavar="FILE", help="another messages.py to time beside")
    args = ap.parse_args()
    if args.against:
        spec = importlib.util.spec_from_file_location("other_messages", args.against)
        assert spec is not None and spec.loader is not None
        other = importlib.util.module_from_spec(spec)
        sys.modules["other_messages"] = other  # dataclasses look their module up
        spec.loader.exec_module(other)
    payloads = _payloads(args.count)
    VehicleStatus.from_json(payloads[0])  # build the validator outside the timing
    size = statistics.median(len(p) for p in payloads)
    check = _time(lambda raw: check_payload(raw, max_bytes=64 * 1024), payloads, args.repeat)
    loads = _time(lambda raw: json.loads(check_payload(raw, max_bytes=64 * 1024)), payloads,
                  args.repeat)
    full = _time(VehicleStatus.from_json, payloads, args.repeat)
    print(f"{args.count} status payloads of {size:.0f} bytes, median of {args.repeat} runs, "
          f"load {os.getloadavg()[0]:.1f}")
    print(f"  payload checks         {check * 1e6:6.1f} µs/msg")
    print(f"  + json.loads           {loads * 1e6:6.1f} µs/msg")
    print(f"  VehicleStatus.from_json {full * 1e6:5.1f} µs/msg "
          f"(fields: {(full - loads) * 1e6:.1f})")
    if args.against:
        payload_list = payloads[: max(1, args.count // 2)]
        mine: list[float] = []
        theirs: list[float] = []
        other.VehicleStatus.from_json(payload_list[0])
        for _ in range(args.repeat * 2):
            mine.append(_time(VehicleStatus.from_json, payload_list, 1))
            theirs.append(_time(other.VehicleStatus.from_json, payload_list, 1))
        print(f"  interleaved, {len(payload_list)} payloads x {args.repeat * 2}: this "
              f"{statistics.median(mine) * 1e6:.1f} µs/msg, {args.against} "
              f"{statistics.median(theirs) * 1e6:.1f} µs/msg")


if __name__ == "__main__":
    main()
