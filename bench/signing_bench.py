"""MAVLink 2 signing benchmark: the cost per message, and streaming CPU for a fleet.

1. Per message (median of ``--batches`` batches of 2000, µs): packing one
   SET_POSITION_TARGET_LOCAL_NED with the driver's encoder (``encode_setpoint``) unsigned and
   signed; verifying one signed frame (:class:`vehicles.signing.SignatureVerifier`); the
   receive path of one LOCAL_POSITION_NED through :meth:`MavLink._on_bytes`, unsigned and
   signed (split, header, signature, decode, state listener).
2. Streaming: ``--vehicles`` drivers (default 30) stream setpoints at ``--rate`` Hz (default
   20) for ``--seconds`` to as many UDP sinks on loopback (a separate process drains them), the
   way the flight's streamer does (one tick: encode + non-blocking send per vehicle). Reported:
   the streaming thread's CPU as a share of one core, and the time of one tick, with and
   without signing (medians over ``--repeats`` runs, alternating).

    /work/main/.venv/bin/python bench/signing_bench.py [--vehicles 30] [--rate 20] [--seconds 5]

Loopback only; the machine may be shared, so quote medians and say so.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from vehicles.driver import VehicleDriver  # noqa: E402
from vehicles.frames import Geodetic  # noqa: E402
from vehicles.link import LinkHub, MavLink, mavlink  # noqa: E402
from vehicles.signing import SignatureVerifier, SigningConfig, signing_timestamp  # noqa: E402
from vehicles.state import StateTracker  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1] / "tests"))
from ports import free_block, free_port  # noqa: E402  (the tests' one free-port helper)

KEY = bytes(range(1, 33))
ORIGIN = Geodetic(47.397742, 8.545594, 488.0)

_SINKS = textwrap.dedent("""
    import selectors, socket, sys
    base, n = int(sys.argv[1]), int(sys.argv[2])
    sel = selectors.DefaultSelector()
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i)); s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
    print("ready", flush=True)
    count = 0
    while True:
        for key, _ in sel.select(1.0):
            try:
                while True:
                    key.fileobj.recv(2048); count += 1
            except BlockingIOError:
                pass
        if not sys.stdin.readable():
            break
""")


def _per_call_us(fn, n: int = 2000, batches: int = 7) -> float:
    times = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(times)


def per_message(batches: int) -> dict[str, float]:
    out: dict[str, float] = {}
    row = np.array([1.0, 2.0, -3.0, 0.5, 0.1, 0.0, 0.01, 0.02, 0.0, 1.2, 0.1])
    for signed in (False, True):
        drv = VehicleDriver("uav1", f"udpin://127.0.0.1:{free_port()}", "px4", ORIGIN, sysid=1,
                            signing=SigningConfig(KEY) if signed else None)
        drv.link.open()
        try:
            out["encode_setpoint_signed_us" if signed else "encode_setpoint_us"] = \
                _per_call_us(lambda d=drv: d.encode_setpoint(1234, row), batches=batches)
        finally:
            drv.close()
    # verification of one signed frame (fresh timestamps: no replay rejections)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = KEY
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp()
    frames = [mav.local_position_ned_encode(i, 1, 2, 3, 0, 0, 0).pack(mav)
              for i in range(2000 * batches)]
    verifier = SignatureVerifier(KEY)
    it = iter(frames)
    verdicts: list[str] = []
    out["verify_signed_frame_us"] = _per_call_us(
        lambda: verdicts.append(verifier.check(next(it), 1, 1)), batches=batches)
    assert set(verdicts) == {"ok"}, set(verdicts)
    # the whole receive path of one message, into a state tracker
    for signed in (False, True):
        link = MavLink(f"udpin://127.0.0.1:{free_port()}", sysid=1,
                       signing=SigningConfig(KEY) if signed else None)
        link.open()
        try:
            tracker = StateTracker("uav1", ORIGIN, lambda b, c: ("X", False))
            link.add_listener(tracker)
            tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            if signed:
                tx.signing.secret_key = KEY
                tx.signing.sign_outgoing = True
                tx.signing.timestamp = signing_timestamp()
            addr = ("127.0.0.1", free_port())  # the peer's address (never bound)
            link._on_bytes(tx.heartbeat_encode(2, 12, 1, 0, 3).pack(tx), addr)  # pin
            data = [tx.local_position_ned_encode(i, 1, 2, 3, 0, 0, 0).pack(tx)
                    for i in range(2000 * batches)]
            it2 = iter(data)
            key = "receive_signed_us" if signed else "receive_unsigned_us"
            out[key] = _per_call_us(lambda lk=link, it=it2, a=addr: lk._on_bytes(next(it), a),
                                    batches=batches)
            assert tracker.snapshot().position_ned is not None
            h = link.health()
            assert h.received >= 2000 * batches and h.replay_dropped == 0
        finally:
            link.close()
    return out


def stream(n: int, rate: float, seconds: float, signed: bool,
           base_port: int) -> dict[str, float]:
    hub = LinkHub()
    drivers = [VehicleDriver(f"uav{i + 1}", f"udpout://127.0.0.1:{base_port + i}", "px4",
                             ORIGIN, sysid=i + 1, hub=hub,
                             signing=SigningConfig(KEY) if signed else None)
               for i in range(n)]
    for d in drivers:
        d.open()
    row = np.array([1.0, 2.0, -3.0, 0.5, 0.1, 0.0, 0.01, 0.02, 0.0, 1.2, 0.1])
    ticks: list[float] = []
    result: dict[str, float] = {}
    sent = [0]

    def run() -> None:
        period = 1.0 / rate
        t0 = time.monotonic()
        c0 = time.thread_time()
        j = 0
        while True:
            deadline = t0 + j * period
            if deadline > t0 + seconds:
                break
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            started = time.perf_counter()
            for d in drivers:
                if d.send_bytes(d.encode_setpoint(j * 50, row)):
                    sent[0] += 1
            ticks.append((time.perf_counter() - started) * 1e3)
            j += 1
        result["cpu_share"] = (time.thread_time() - c0) / (time.monotonic() - t0)

    th = threading.Thread(target=run)
    th.start()
    th.join()
    for d in drivers:
        d.close()
    hub.close()
    return {"cpu_share_one_core": result["cpu_share"],
            "tick_ms_p50": float(np.percentile(ticks, 50)),
            "tick_ms_p99": float(np.percentile(ticks, 99)),
            "sent": float(sent[0]), "expected": float(n * len(ticks))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=30)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batches", type=int, default=7)
    args = ap.parse_args()

    print("per message (median µs):")
    pm = per_message(args.batches)
    for k, v in pm.items():
        print(f"  {k:28s} {v:8.2f}")
    base_port = free_block(args.vehicles)  # the sinks bind base_port + i
    sinks = subprocess.Popen([sys.executable, "-c", _SINKS, str(base_port), str(args.vehicles)],
                             stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    assert sinks.stdout is not None and sinks.stdout.readline().strip() == "ready"
    runs: dict[bool, list[dict[str, float]]] = {False: [], True: []}
    try:
        for _ in range(args.repeats):
            for signed in (False, True):
                runs[signed].append(stream(args.vehicles, args.rate, args.seconds, signed,
                                           base_port))
    finally:
        sinks.kill()
        sinks.wait()
    summary: dict[str, object] = {"per_message_us": pm}
    print(f"streaming {args.vehicles} vehicles at {args.rate:g} Hz for {args.seconds:g} s, "
          f"median of {args.repeats} runs:")
    for signed in (False, True):
        r = runs[signed]
        med = {k: statistics.median(x[k] for x in r) for k in r[0]}
        summary["signed" if signed else "unsigned"] = med
        print(f"  {'signed  ' if signed else 'unsigned'}: streamer CPU "
              f"{100 * med['cpu_share_one_core']:5.2f} % of a core, tick p50 "
              f"{med['tick_ms_p50']:.3f} ms, p99 {med['tick_ms_p99']:.3f} ms, "
              f"sent {int(med['sent'])}/{int(med['expected'])}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
