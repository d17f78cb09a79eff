"""The conformance bench's PX4 SIH configuration, its mid-flight disturbance and the replans
read back from a flight log.

**Height estimate.** Stock PX4 main takes GPS as its height reference (``EKF2_HGT_REF`` 1,
barometer and rangefinder fused beside it with estimated biases). SIH's simulated GPS altitude
is white noise of σ 0.5 m at 8 Hz (``SensorGpsSim``), its barometer 1 Pa RMS (≈ 0.08 m)
without drift (``SensorBaroSim``), both on SIH's ground truth; its downward rangefinder reads
the true height (``Sih::send_dist_snsr``). Measured against that rangefinder
(:mod:`executor.analysis.estimator`: e_z = z_est − range), over 2–10 flights each:

* stock: e_z −0.94…+0.79 m; 3 ground contacts in 10 flights, two at the first samples' 1 m
  hover, one mid-mission (the estimate read 0.72–0.77 m while the vehicle sat on the ground);
* ``EKF2_HGT_REF`` 0 (barometer): each vehicle stood 0.2–0.7 m below z = 0 on its own ground
  — ``SENS_BAR_AUTOCAL`` 1 recalibrates the barometer to the GNSS altitude after the origin
  altitude was set, moving its height by up to 0.9 m;
* and ``SENS_BAR_AUTOCAL`` 0: e_z up to +1.09 m, a contact in 1 of 2 flights;
* and ``EKF2_GPS_CTRL`` 5 (no GNSS altitude at all): e_z up to +1.18 m, contacts in 2 of 3
  flights; the estimate rose about 1 m above an exact barometer within a flight (PX4 weighs
  the barometer as 3.5 m noisy, ``EKF2_BARO_NOISE``);
* ``EKF2_HGT_REF`` 2 with ``EKF2_RNG_CTRL`` 2 (rangefinder): no arming ("height estimate
  not stable": SIH's rangefinder reads 0 m on the ground, below ``EKF2_MIN_RNG``).

No height configuration of PX4 takes the ±1 m error out on SIH, so the bench flies PX4 as it
is (``--px4-param NAME=VALUE`` sets a parameter at start-up through PX4's own
``PX4_PARAM_<NAME>`` variables, before EKF2 starts). What keeps a vehicle off its ground is
the mission's clearance: ``--px4-start-z 1.5`` flies the mission's first and last hover at
1.5 m instead of 1 m (home boxes as they are): one contact of 0.1 s in 13 flights (vs 3 in
10 at 1 m), e_z −0.99…+0.90 m.

**Home altitude.** For 120 s after takeoff PX4 corrects its home altitude whenever the
barometer and the integrated GNSS velocity agree better with each other than with the GNSS
altitude (``HomePosition::update``, ``kHomePositionCorrectionTimeWindow``), from one GNSS
sample at a time: on SIH's white GNSS altitude noise it moved home 30–60 times a flight,
over 2.5–3.7 m. ``GF_MAX_VER_DIST`` is a height above that home, so PX4's altitude fence
moves with it (a vehicle at 3.4 m breached a 4.8 m ceiling and was landed by its failsafe).

**Disturbance.** PX4 SIH has no wind and no push. Its drag is ``F = −SIH_KDV · v``
(``Sih::generate_force_and_torques``, re-read on every parameter update): the bench steps
``SIH_KDV`` from 1 to :data:`KDV_STEP` on the last vehicle 6 s into the mission (it then
moves at about 1 m/s) and restores it as soon as the executor reports that vehicle's first
replan, or after :data:`KDV_SECONDS` (a gust that lasts until the vehicle is off its plan; the
replan is then flown in still air). At 1 m/s that is 14 N more drag on the 1 kg airframe;
PX4's velocity loop (``MPC_XY_VEL_P_ACC`` 1.8, integral 0.4) lets it fall behind by more than
η = 1 m within about 1.4 s. Held for the whole 3 s at 10 N/(m/s) (measured), the vehicle stayed
about 1.1 m off every replan made inside the gust, and its PX4 velocity integral, wound up
against the drag, carried it past the rejoin afterwards. A lowered ``MPC_XY_VEL_MAX`` does not
push it off at all: the
acceleration feed-forward stlfleet sends is added after the velocity limit
(``PositionControl::_velocityControl``), and the vehicle fell only 0.67 m behind.
ArduPilot: ``SIM_SHOVE_X`` / ``SIM_SHOVE_TIME`` (a 10 m/s² push for 0.6 s).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

KDV_STEP = 15.0  # N/(m/s): SIH drag during the disturbance (stock SIH_KDV 1.0)
KDV_SECONDS = 3.0  # s of mission time at most
DISTURB_AT = 6.0  # s of mission time


def parse_params(items: list[str] | None) -> dict[str, float]:
    """``NAME=VALUE`` items (``--px4-param``) as a dict; a malformed one raises ValueError
    naming it."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError
            out[name.strip().upper()] = float(value)
        except ValueError:
            raise ValueError(f"--px4-param {item!r}: expected NAME=VALUE (a number)") from None
    return out


def px4_param_env(params: dict[str, float]) -> dict[str, str]:
    """PX4's start-up parameter variables (``rcS``: ``PX4_PARAM_<NAME>=<value>`` → ``param
    set``, before the estimator starts). Integral values are written as integers (an INT32
    parameter set from "0.0" would be refused)."""
    return {f"PX4_PARAM_{k}": (str(int(v)) if float(v).is_integer() else repr(float(v)))
            for k, v in params.items()}


@dataclass
class Disturbance:
    """The disturbance of one flight on one vehicle (module docstring), called with the
    mission time while the flight runs; :meth:`restore` puts every parameter back, also when
    the flight ended before the step did."""

    vehicle_id: str
    flavour: str
    set_param: Callable[[str, float], float | None]  # (name, value) → value before
    at: float = DISTURB_AT
    seconds: float = KDV_SECONDS
    kdv: float = KDV_STEP
    applied_at: float | None = None
    restored_at: float | None = None
    before: float | None = None
    last_t: float = math.nan  # the latest mission time seen
    released_by: str = ""  # what ended the step: "replan" | "time" | "" (the flight)

    def __call__(self, mt: float) -> None:
        self.last_t = mt
        if self.applied_at is None and mt >= self.at:
            self.applied_at = mt
            if self.flavour == "ardupilot":
                self.set_param("SIM_SHOVE_TIME", 600)  # ms; SITL clears both after the push
                self.set_param("SIM_SHOVE_X", 10.0)  # m/s², north
                self.restored_at = mt
            else:
                self.before = self.set_param("SIH_KDV", self.kdv)
        if (self.applied_at is not None and self.restored_at is None
                and mt >= self.applied_at + self.seconds):
            self.released_by = "time"
            self.restore(mt)

    def output(self, text: str) -> None:
        """The executor's output since the last call: its first replan of the disturbed
        vehicle (``<id>: replan (...``) ends the step."""
        if (self.applied_at is not None and self.restored_at is None
                and f"{self.vehicle_id}: replan (" in text):
            self.released_by = "replan"
            self.restore(self.last_t)

    def restore(self, mt: float | None = None) -> None:
        if self.applied_at is None or self.restored_at is not None:
            return
        self.set_param("SIH_KDV", self.before if self.before is not None else 1.0)
        self.restored_at = mt if mt is not None else math.nan

    def window(self) -> tuple[float, float] | None:
        """Mission seconds from the step to its end (the end nan when the flight ended
        first)."""
        if self.applied_at is None:
            return None
        return self.applied_at, self.restored_at if self.restored_at is not None else math.nan

    def describe(self) -> str:
        if self.applied_at is None:
            return f"{self.vehicle_id}: not disturbed (the mission ended before {self.at:.0f} s)"
        if self.flavour == "ardupilot":
            return (f"{self.vehicle_id}: SIM_SHOVE_X 10 m/s² for 0.6 s at t = "
                    f"{self.applied_at:.1f} s")
        why = {"replan": " at its replan", "time": " after its time"}.get(self.released_by, "")
        end = (f"restored at t = {self.restored_at:.1f} s{why}"
               if self.restored_at is not None and math.isfinite(self.restored_at)
               else "restored after the flight")
        return (f"{self.vehicle_id}: SIH_KDV {self.before if self.before is not None else '?'}"
                f" → {self.kdv:g} at t = {self.applied_at:.1f} s, {end}")


def deviation_after(log: Any, vid: str, t0: float, seconds: float = 4.0) -> float | None:
    """The greatest distance (m) of ``vid``'s position from the setpoint streamed for the same
    mission time over [t0, t0 + seconds] (the plan, or its replacement once spliced)."""
    v = getattr(log, "vehicles", {}).get(vid)
    if v is None or len(v.t) < 2 or len(v.setpoint_t) < 2:
        return None
    m = (v.setpoint_t >= t0) & (v.setpoint_t <= t0 + seconds)
    if not m.any():
        return None
    ts = v.setpoint_t[m]
    p = np.column_stack([np.interp(ts, v.t, v.position[:, k]) for k in range(3)])
    return float(np.linalg.norm(p - v.setpoint_p[m], axis=1).max())


@dataclass
class ReplanRecord:
    """One replan as its ``replan`` event logged it: when it triggered (mission s), the
    method flown, how long it took (s), its slack before the splice deadline (s; < 0 late),
    and whether its splice was flown after its time (``splice`` ``slip`` > 0)."""

    vehicle: str | None
    t: float
    result: str
    method: str
    latency: float | None
    slack: float | None
    slipped: bool

    @property
    def late(self) -> bool:
        return (self.result == "late" or self.slipped
                or (self.slack is not None and self.slack < 0))


def replans_of(log: Any) -> list[ReplanRecord]:
    """Every single-vehicle replan of a flight log, with its method and lateness."""
    slips = [(e.vehicle, float(e.fields.get("slip") or 0.0)) for e in log.events_of("splice")]
    out = []
    for e in log.events_of("replan"):
        f = e.fields
        slipped = any(vid == e.vehicle and s > 0 for vid, s in slips)
        slack = f.get("deadline_slack")
        out.append(ReplanRecord(e.vehicle, float(f.get("t_trigger", e.t)), str(f.get("result")),
                                str(f.get("method") or f.get("result") or "?"),
                                f.get("latency"), None if slack is None else float(slack),
                                slipped))
    return out


def describe_replans(records: list[ReplanRecord]) -> str:
    """``N (method×n, …; slack min s; L late)`` for the table, ``0`` without replans."""
    if not records:
        return "0"
    methods: dict[str, int] = {}
    for r in records:
        methods[r.method] = methods.get(r.method, 0) + 1
    kinds = ",".join(f"{m}×{n}" for m, n in sorted(methods.items()))
    slacks = [r.slack for r in records if r.slack is not None]
    slack = f"; slack ≥ {min(slacks):+.2f} s" if slacks else ""
    late = sum(1 for r in records if r.late)
    return f"{len(records)} ({kinds}{slack}; {late} late)"


def read_log(path: Path) -> Any | None:
    """The flight log at ``path`` or None (missing or unreadable)."""
    from executor.log.reader import read_flight_log

    try:
        return read_flight_log(path) if path.exists() else None
    except Exception:  # noqa: BLE001 - an unreadable log has no replans to show
        return None
