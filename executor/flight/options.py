"""A flight's knobs (:class:`FlightOptions`) and its outcome (:class:`FlightResult`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class FlightOptions:
    """Knobs of a flight (times in vehicle seconds: they scale with the speedup)."""

    speedup: float = 1.0
    # a fleet's lockstep file (sitl_mock.lockstep): simulated vehicles on this machine and
    # the executor clock hold for each other instead of failing safe when one is descheduled
    lockstep: str | None = None
    # without a lockstep file, the mission clock does not run ahead of the slowest vehicle's
    # own clock (ATTITUDE time_boot_ms; executor.flight.pace): a SITL slower than wall time
    # is flown its plan at the plan's own pace
    follow_vehicle_clock: bool = True
    connect_timeout: float = 15.0
    min_battery: float = 0.3  # remaining fraction needed to start
    max_heartbeat_age: float = 2.0
    max_loss: float = 0.1
    # the transit gate averages position and heading over ``arrive_window`` (real PX4 wanders
    # 0.3–0.4 m at 0.25–0.33 m/s in hover: an instantaneous 0.3 m / 0.3 m/s gate waits for luck)
    arrive_tolerance: float = 0.4  # m: mean position within this of the first sample
    arrive_yaw_tolerance: float = math.radians(10.0)  # rad: mean heading within this of ψ(0)
    arrive_window: float = 1.0  # s
    arrive_max_speed: float = 0.4  # m/s: mean speed over the window
    arrive_max_yaw_rate: float = math.radians(10.0)  # rad/s: mean turn rate over the window
    arrive_timeout: float = 30.0  # beyond the transit's own duration
    # the gate also takes the means over this long window once the transit has lasted its
    # own duration plus this long (wind, turbulence: a windy hover averages out over seconds)
    arrive_long_window: float = 3.0  # s
    # s the fleet holds at its first samples for the start conditions (the replanner ready)
    # before the flight is aborted and everyone lands
    start_wait_timeout: float = 120.0
    home_hold: float = 1.0  # least hold at the last sample before landing
    settle_window: float = 1.0  # s: the final landing waits for a settled mean position
    settle_max_speed: float = 0.4  # m/s (PX4 wanders at 0.25–0.33 m/s in hover)
    settle_timeout: float = 10.0  # s: then LAND anyway (with a warning naming the drone)
    # a vehicle its autopilot stopped (fence breach, failsafe) is landed once it has held for
    # recover_settle s, its mean position moving slower than recover_speed
    # (executor.flight.recovery)
    recover_speed: float = 0.1  # m/s
    recover_settle: float = 4.0  # s
    interrupt_hold: float = 2.0  # hold before landing after Ctrl-C
    land_timeout: float = 60.0
    land_attempts: int = 3  # LAND commands before a vehicle is reported as refusing
    land_retry: float = 1.0  # s between LAND attempts
    land_confirm: float = 2.5  # s for the heartbeat to show the land mode after an ack
    disarm_wait: float = 4.0  # s on the ground before a disarm is commanded (auto-disarm)
    progress_period: float = 1.0  # s between landing progress events
    transit_speed: float = 0.6  # fraction of each vehicle's limits used off-plan
    preflight_only: bool = False
    install_signal_handlers: bool = True
    switch_interval: float = 0.005  # GIL switch interval while streaming (s)
    # SCHED_FIFO (if permitted) for the streamer (10), the receiver (9) and the log writer (1):
    # the threads that hold the GIL the streamer needs must not wait behind other processes
    realtime: bool = True
    record_timing: bool = False  # keep each tick's send times (Streamer.timing), for bench/
    # drag feed-forward: a + k·v with k per vehicle from the mission's
    # ``drag_feedforward`` (0 when unset), estimated online from the mission's motion
    drag_feedforward: bool = True
    drag_adapt: bool = True
    drag_gain: float = 0.25  # 1/s² per s of residual lag (vehicles.drag.DragEstimator)
    drag_max_rate: float = 0.25  # 1/s per s (slow: hover wander is not drag)
    drag_window: float = 2.0  # s
    # velocity-estimate feed-forward: v + b̂ with b̂ what each vehicle's velocity estimate
    # says beyond its own position estimate's motion (vehicles.velocity_bias)
    velocity_bias_feedforward: bool = True
    # the geofence: uploaded before arming, read back; breach action
    fence: bool = True
    fence_action: str = "hold"
    # GCS-loss failsafe for the flight when the vehicle has none (docs/safety.md): land, rtl,
    # hold, or None to leave the vehicle's own setting alone
    gcs_loss_action: str | None = "land"
    param_timeout: float = 1.0  # s per parameter / fence step (x retries)
    # requests per parameter / fence step: on a link losing 20 % each way a request and its
    # answer both arrive with p = 0.64; 8 tries fail with p = 0.36⁸ ≈ 3e-4
    param_retries: int = 8


@dataclass
class FlightResult:
    """``ok``: flown to the end, nobody lost, not interrupted. ``bad_input``: the problems are
    bad input (a link that cannot be opened, a plan the gate refuses): exit 2. ``airborne``:
    vehicles not confirmed disarmed on the ground at the end (ours and released ones)."""

    ok: bool
    stage: str
    problems: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    interrupted: int = 0
    log_path: Path | None = None
    bad_input: bool = False
    airborne: list[str] = field(default_factory=list)
    mission_started: bool = False
