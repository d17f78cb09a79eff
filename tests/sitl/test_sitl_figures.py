"""The mock flies like the real autopilots (issue 15 §1): its step, climb, line-lag and
circle figures against the numbers measured on real PX4 (SIH, stock parameters) and real
ArduCopter SITL, within the tolerances stated here (and in sitl_mock/README.md).

PX4 figures are medians over seeds with PX4's realism on (the estimator wander shifts single
runs by a few decimetres, as it did on the real vehicle); bench/sitl_bench.py prints the same.
"""

from __future__ import annotations

import statistics

import mock_figures as F
import pytest


def median_of(fn, seeds, field):
    return statistics.median(getattr(fn(s), field) for s in seeds)


# (figure, reference measured on the real autopilot, accepted range) ------------------------
PX4_STEP = {  # 3 m step north from hover, position-only setpoint in OFFBOARD
    "first_within": (2.4, 3.4, (2.2, 3.6)),  # s until first within 0.3 m
    "overshoot": (0.28, 0.48, (0.2, 0.6)),  # m
    "peak_speed": (1.7, 1.85, (1.5, 2.0)),  # m/s
}
PX4_CLIMB = {  # 3 m climb from the ground in OFFBOARD, motors spooled up
    "first_within": (4.2, 5.4, (4.0, 5.8)),
    "peak_speed": (1.4, 1.7, (1.3, 1.85)),
}
# "Why PX4 lags": along-track median (m), best-fit lag (s), heading median (deg). The yaw-only
# heading (no yaw rate sent) is re-measured on PX4 752ecd3 SIH with ATTITUDE at 50 Hz: 0.9 and
# 1.3° for p, v, a + yaw (the steady r / MC_YAW_P = 2.5 / 2.8 = 0.9°: PX4 compensates
# MC_YAW_WEIGHT in the yaw gain); the 2.1–2.2° once listed matched only a mock whose gain was
# MC_YAW_P·MC_YAW_WEIGHT. The heading loop does not depend on the translational feed-forward.
PX4_LINE = {
    "position+yaw": ((1.12, 1.26, 1.1), ((0.85, 1.45), (1.0, 1.55), (0.6, 1.8))),
    "+velocity": ((0.39, 0.51, 1.1), ((0.2, 0.6), (0.2, 0.7), (0.6, 1.8))),
    "+acceleration": ((0.40, 0.56, 1.1), ((0.2, 0.6), (0.2, 0.7), (0.6, 1.8))),
    "+yaw rate": ((0.29, 0.31, 0.4), ((0.15, 0.45), (0.15, 0.5), (0.15, 0.8))),
    "+drag 1.0": ((0.19, -0.02, 0.4), ((0.0, 0.3), (-0.15, 0.15), (0.15, 0.8))),
}


def test_px4_step_and_climb_like_real_px4():
    for field, (lo, hi, (a, b)) in PX4_STEP.items():
        value = median_of(lambda s: F.step_response("px4", "x", seed=s), range(7), field)
        assert a <= value <= b, f"3 m step {field}: {value:.2f} (real {lo}-{hi})"
    for field, (lo, hi, (a, b)) in PX4_CLIMB.items():
        value = median_of(lambda s: F.climb_from_ground("px4", seed=s), range(3), field)
        assert a <= value <= b, f"3 m climb {field}: {value:.2f} (real {lo}-{hi})"


@pytest.mark.parametrize("variant", list(PX4_LINE))
def test_px4_lags_like_real_px4(variant):
    ref, ranges = PX4_LINE[variant]
    figs = [F.line_lag("px4", variant, seed=s) for s in range(3)]
    got = (statistics.median(f.along_track_median for f in figs),
           statistics.median(f.lag for f in figs),
           statistics.median(f.heading_median_deg for f in figs))
    for name, value, r, (a, b) in zip(("along-track", "lag", "heading"), got, ref, ranges,
                                      strict=True):
        assert a <= value <= b, f"{variant} {name}: {value:.2f} (real {r})"


def test_px4_circle_lags_by_the_drag_it_does_not_pay_for():
    """p/v/a feed-forward on a circle: the lag v / (MPC_XY_VEL_P_ACC * MPC_XY_P) ~ 0.5 s that
    real PX4 showed (0.5-0.56 s, tracking 0.39-0.68 m median on the paper plan)."""
    figs = [F.circle_tracking("px4", seed=s, duration=25.0) for s in range(3)]
    lag = statistics.median(f.lag for f in figs)
    med = statistics.median(f.median for f in figs)
    assert 0.4 <= lag <= 0.65, lag
    assert 0.35 <= med <= 0.7, med
    ideal = F.circle_tracking("px4", ideal=True, duration=25.0, params={})
    assert 0.4 <= ideal.lag <= 0.6


def test_px4_timings_like_real_px4():
    t = F.timings("px4")
    assert 6.5 <= t.ready_to_arm <= 7.5  # "ready to arm about 7 s after boot"
    assert 1.2 <= t.offboard_loss <= 1.5 and t.failsafe_mode == "POSCTL"  # 1.2-1.5 s
    assert t.heartbeat_period == pytest.approx(1.0, abs=0.01)  # fixed at 1 Hz


AP_STEP = {  # real ArduCopter SITL, 3 m step in GUIDED: (reference, tolerance)
    "first_within": (2.5, 0.3), "settled": (3.0, 0.5), "overshoot": (0.17, 0.08),
    "peak_speed": (1.8, 0.15)}


def test_ardupilot_step_like_arducopter():
    f = F.step_response("ardupilot", "x")
    for field, (ref, tol) in AP_STEP.items():
        value = getattr(f, field)
        assert abs(value - ref) <= tol, f"{field}: {value:.2f} (ArduCopter {ref})"


def test_ardupilot_tracks_like_arducopter():
    """ArduCopter GUIDED with p/v/a targets tracked the paper plan to 0.05-0.07 m (median)."""
    c = F.circle_tracking("ardupilot", duration=25.0)
    assert c.median <= 0.1 and abs(c.lag) <= 0.1, c
    line = F.line_lag("ardupilot", "+acceleration")
    assert line.along_track_median <= 0.1 and abs(line.lag) <= 0.1, line
    # without the yaw rate ArduCopter holds the yaw rate at 0 and lags the heading
    assert F.line_lag("ardupilot", "+yaw rate").heading_median_deg < \
        line.heading_median_deg


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_tracking_does_not_depend_on_the_heading(autopilot):
    """Regression: the tilt was computed for heading 0 in the ArduPilot controller, so a
    vehicle facing elsewhere flew its acceleration in a rotated direction (0.7 m off)."""
    facing = F.circle_tracking(autopilot, ideal=True, duration=20.0, yaw=1.2)
    north = F.circle_tracking(autopilot, ideal=True, duration=20.0, yaw=0.0)
    assert facing.median == pytest.approx(north.median, abs=0.02)
    assert facing.lag == pytest.approx(north.lag, abs=0.03)
