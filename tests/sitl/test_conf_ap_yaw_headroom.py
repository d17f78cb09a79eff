"""ArduCopter GUIDED clamps the heading-rate feed-forward and its own correction together at
ATC_SLEW_YAW (``input_thrust_vector_heading_rad``: ``input_shaping_angle`` adds the correction
to the feed-forward, then limits the sum to the slew): a heading planned at the slew rate can
never win back a lag, one planned below it can. Measured on real ArduCopter master, the
built-in plan at 60°/s: uav3 up to 26° behind; the mock does the same."""

from __future__ import annotations

import math

from sitl_gcs import InProcessSim, M
from test_sitl_fence import ap_guided_hover

MASK_P_YAW_RATE = 8 | 16 | 32 | 64 | 128 | 256  # position + yaw + yaw rate


def _error_after_a_lag(rate_dps: float, lag_deg: float = 20.0, seconds: float = 3.0) -> float:
    """Heading error (deg) after ``seconds`` of a profile turning at ``rate_dps`` that starts
    ``lag_deg`` ahead of the vehicle."""
    sim = InProcessSim("ardupilot")
    ap_guided_hover(sim, 3.0)
    t0, yaw0 = sim.t, sim.ap.est.yaw
    r, lead = math.radians(rate_dps), math.radians(lag_deg)

    def make():
        yaw = yaw0 + lead + r * (sim.t - t0)
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        return sim.tx.set_position_target_local_ned_encode(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, MASK_P_YAW_RATE, 0.0, 0.0, -3.0, 0, 0, 0, 0, 0, 0,
            yaw, r)
    sim.stream = make
    sim.run(seconds)
    want = yaw0 + lead + r * (sim.t - t0)
    return abs(math.degrees((sim.ap.est.yaw - want + math.pi) % (2 * math.pi) - math.pi))


def test_a_heading_at_the_slew_rate_never_wins_back_a_lag():
    # the initial 20° plus what the spin-up at ATC_ACCEL_Y_MAX lost (60²/(2·270) = 6.7°)
    assert 20.0 <= _error_after_a_lag(60.0) <= 30.0


def test_a_heading_below_the_slew_rate_does():
    assert _error_after_a_lag(45.0) < 3.0
