"""The monitor's options, its records and small conversions."""


from __future__ import annotations

import argparse
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planning.replan import AutopilotLimits as AutopilotCaps
from planning.replan import (
    ReplanSettings,
)
from planning.task_service import ServiceTracker
from planning.trajectory import VehicleTrajectory

log = logging.getLogger(__name__)


# flight-event kind -> bus event kind (others keep their kind: the set is open)
_BUS_KIND = {
    "mode": "mode_change",
    "offboard_lost": "failsafe",
    "link_ok": "link_restored",
    "mission_start": "mission_started",
    "mission_end": "mission_done",
}
_SEVERITY = {"debug": "info", "info": "info", "warning": "warning", "error": "error",
             "critical": "critical", "fatal": "critical"}


class MonitorArgumentError(ValueError):
    """A bad monitor option; ``str()`` is one line naming the option."""


@dataclass
class MonitorOptions:
    """Knobs of the monitor (times in mission / vehicle seconds unless said otherwise)."""

    replan: bool = True  # False: publish, track and mark losses, but never replan
    lost_timeout: float = 1.5  # s without a position / heartbeat / status -> lost
    threshold: float | None = None  # η (m), default mission.safety.replan_threshold
    status_every: int = 1  # publish every n-th streamer tick
    replan_latency: float = 0.3  # first guess of a single-drone replan (wall s)
    attrition_latency: float = 1.0  # first guess of a reassignment (wall s)
    late_tolerance: float = 0.2  # m: a late reassignment is spliced later if it is this close
    latency_margin: float = 0.05  # wall s added to the expected latency
    settle: float = 0.1  # s after a splice before the trigger is evaluated again
    hold_retry: float = 1.0  # s between replans of a holding drone
    prebuild: bool = True  # build the flight's solvers at attach; the clock waits for them
    # with ``prebuild``: the mission clock waits for the solvers (the "replanner" start
    # condition); False starts it regardless (solvers still built at attach, used once ready)
    wait_for_solvers: bool = True
    worker: bool = True  # builds and solves in a worker process (planning.replan.worker)
    worker_nice: int = 0  # added to the worker's niceness
    # added again once the mission clock runs: the flight loop (and, in a dry run, the mocks)
    # win the cores over the worker's remaining builds and its solves (deadline-bound anyway)
    worker_nice_in_flight: int = 5
    worker_initializer: Callable[[], None] | None = None  # run first in the worker (tests)
    freeze_drag: bool = True  # freeze the drag estimate of a vehicle being corrected
    latency_quantile: float = 0.95  # of the measured latencies, for the splice time
    forecast: bool = True  # replan when a sub-specification is forecast to fail
    forecast_every: float = 0.25  # s of mission time between forecasts of one drone
    forecast_window: float = 2.0  # s of flown samples the lag is fitted on
    forecast_cooldown: float = 2.0  # s before the same sub-specification triggers again
    forecast_max_lag: float = 2.0  # s
    predict_omega: float = 1.3  # rad/s: closed-loop tracking of the streamed reference
    # a drone still more than settle_fraction x η off its plan settle_check s after its
    # rejoin is replanned once more from where it is (a gust winds up the autopilot's
    # velocity integrator, which the splice-time prediction does not know: the drone then
    # overshoots the correction and flies the plan 0.6 m off it for seconds, within η)
    settle_check: float = 1.0  # s after a rejoin (0: never)
    settle_fraction: float = 0.5
    settings: ReplanSettings = field(default_factory=ReplanSettings)


# ---- tasks done from the flown positions ------------------------------------------------------

#: Which task units the fleet has served, from the flown positions: the one definition
#: ``executor analyze`` uses too (:class:`planning.task_service.ServiceTracker`: a unit is
#: served by the first drone whose run of grid samples inside it reaches its dwell / sweep
#: time, eq. 3e/3f), fed with (vehicle, t, p) samples in time order per vehicle.
TaskTracker = ServiceTracker


# ---- records ------------------------------------------------------------------------------------


@dataclass
class ReplanRecord:
    """One replan as the monitor saw it (also logged as a ``replan`` event)."""

    vehicle: str
    trigger: str
    deviation: float | None
    t_trigger: float  # mission time
    result: str  # rejoined | rest_of_mission | hold | reassigned | late | superseded | ...
    latency: float  # wall s from the trigger to the splice (or to the decision)
    splice_time: float | None
    robustness: float | None
    plan_version: int | None
    message: str = ""


@dataclass
class _Trigger:
    vehicle: str
    deviation: float
    t_mission: float
    wall: float
    reason: str
    resume: bool = False
    fields: dict[str, Any] = field(default_factory=dict)



# ---- helpers ------------------------------------------------------------------------------------


def replan_caps(limits: Any) -> AutopilotCaps | None:
    """:class:`planning.replan.AutopilotLimits` from the flight's
    :class:`executor.flight.plan_gate.AutopilotLimits` (a limit the vehicle did not report does not
    cap anything); None when none is known."""
    fields = ("horizontal_speed", "up_speed", "down_speed", "horizontal_accel", "up_accel",
              "down_accel")
    values = {f: getattr(limits, f, None) for f in fields}
    if all(v is None for v in values.values()):
        return None
    return AutopilotCaps(**{f: float(v) if v is not None else UNCAPPED
                            for f, v in values.items()})


UNCAPPED = 1e6  # m/s, m/s²: a bound nothing reaches


def _on_grid(traj: VehicleTrajectory, ts: float, k_end: int) -> VehicleTrajectory:
    """``traj`` sampled on t_k = k·Ts, k = 0..max(k_end, its own end) (held at its end)."""
    k_last = max(k_end, int(math.ceil(traj.t[-1] / ts - 1e-9)))
    t = np.arange(k_last + 1) * ts
    if len(traj.t) == len(t) and np.allclose(traj.t, t, atol=1e-9):
        return traj
    tt = np.clip(t, traj.t[0], traj.t[-1])
    cols = [np.column_stack([np.interp(tt, traj.t, arr[:, j]) for j in range(3)])
            for arr in (traj.p, traj.v, traj.a)]
    past = t > traj.t[-1]
    cols[1][past] = 0.0
    cols[2][past] = 0.0
    yaw = np.interp(tt, traj.t, np.unwrap(traj.yaw))
    return VehicleTrajectory(traj.vehicle_id, t, cols[0], cols[1], cols[2], yaw)



def options_from_args(args: argparse.Namespace) -> MonitorOptions:
    """:class:`MonitorOptions` from the flags; :class:`MonitorArgumentError` on bad values."""
    timeout = float(getattr(args, "lost_timeout", MonitorOptions.lost_timeout))
    if not (math.isfinite(timeout) and timeout > 0):
        raise MonitorArgumentError(f"--lost-timeout: must be a positive number of seconds, "
                                   f"not {timeout:g}")
    return MonitorOptions(replan=not getattr(args, "no_replan", False), lost_timeout=timeout)


