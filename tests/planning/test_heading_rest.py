"""The planned heading meets every dwell's heading from its first sample (the smoothing
included), starts and ends at rest, and degrades gracefully where two holds are too close."""

from __future__ import annotations

import math

import numpy as np

from planning.heading import rate_limited

TS = 0.05
RATE, ACCEL = math.radians(60), math.radians(60)


def _hold(n: int, runs: list[tuple[int, int, float]], free: float = 0.0):
    psi = np.full(n, free)
    held = np.zeros(n, dtype=bool)
    for a, b, value in runs:
        psi[a:b] = value
        held[a:b] = True
    return psi, held


def test_a_dwell_is_faced_from_its_first_sample():
    psi, held = _hold(200, [(100, 120, -math.pi / 2)])
    out = rate_limited(psi, TS, RATE, max_accel=ACCEL, held=held)
    assert np.max(np.abs(out[held] + math.pi / 2)) < 1e-9
    step = np.diff(out)
    assert np.max(np.abs(step)) <= RATE * TS + 1e-12
    assert np.max(np.abs(np.diff(step))) <= ACCEL * TS**2 + 1e-12


def test_the_heading_starts_and_ends_at_rest():
    psi = np.linspace(0.0, 3.0, 120)  # a drone turning all the time
    out = rate_limited(psi, TS, RATE, max_accel=ACCEL)
    assert abs(out[1] - out[0]) / TS < 0.05 * RATE
    assert abs(out[-1] - out[-2]) / TS < 0.05 * RATE


def test_holds_too_close_for_the_widening_are_still_met_closely():
    # 180° between two sweeps 3.4 s apart: 3 s of turning at 60°/s, no room to widen fully
    psi, held = _hold(300, [(40, 70, math.pi), (138, 168, 0.0)])
    out = rate_limited(psi, TS, RATE, max_accel=ACCEL, held=held)
    err = np.degrees(np.abs((out - psi + np.pi) % (2 * np.pi) - np.pi))[held]
    assert np.median(err) < 2.0 and err.max() < 15.0
    assert np.max(np.abs(np.diff(out))) <= RATE * TS + 1e-12
