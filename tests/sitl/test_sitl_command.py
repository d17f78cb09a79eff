"""``executor sitl``: starts N vehicles, prints URLs, stops cleanly on SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from ports import free_block
from sitl_gcs import PX4_BANK, Gcs


def test_executor_sitl_starts_prints_and_stops():
    base = free_block(2, PX4_BANK)
    proc = subprocess.Popen(
        [sys.executable, "-m", "executor", "sitl", "--count", "3", "--base-port", str(base),
         "--speedup", "2", "--ready-delay", "0.5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = [proc.stdout.readline() for _ in range(4)]
    urls = [ln.split()[3] for ln in lines[:3]]
    assert urls == [f"udpin://127.0.0.1:{base + i}" for i in range(3)], lines
    assert "3 vehicle(s) up" in lines[3]
    for i in range(3):
        g = Gcs(base + i)
        try:
            assert g.wait_connected(30).get_srcSystem() == i + 1
        finally:
            g.close()
    children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                              text=True).stdout.split()
    assert len(children) == 3
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 0
    time.sleep(0.2)
    for pid in children:
        try:
            os.kill(int(pid), 0)
            raise AssertionError(f"vehicle {pid} still running")
        except ProcessLookupError:
            pass
    proc.stdout.close()
    proc.stderr.close()


def test_executor_sitl_rejects_bad_faults_file(tmp_path):
    bad = tmp_path / "f.yaml"
    bad.write_text("- {at: 1, kind: wind}\n")
    r = subprocess.run([sys.executable, "-m", "executor", "sitl", "--faults", str(bad)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and str(bad) in r.stderr
    assert "events[0].speed" in r.stderr
