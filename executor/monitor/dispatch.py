"""Single-drone replans: splice timing, state prediction, the replanner's result spliced."""


from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from typing import Any

from executor.monitor.options import (
    ReplanRecord,
    _Trigger,
)
from planning.replan import (
    DroneState,
    ReplanRequest,
    ReplanResult,
    SpliceTiming,
    route_units,
)
from planning.trajectory import VehicleTrajectory

log = logging.getLogger(__name__)


class _SingleReplans:
    """Single-drone replans (a part of :class:`Monitor`)."""

    # ---- single-drone replans ------------------------------------------------------------------
    def _single(self, trig: _Trigger) -> None:
        vid = trig.vehicle
        result = "failed"
        try:
            result = self._single_inner(trig)
        except Exception:  # noqa: BLE001
            log.exception("replan of %s failed", vid)
            with self._lock:
                self._quiet_until[vid] = self._now() + self.options.hold_retry
        finally:
            with self._lock:
                self._busy.discard(vid)
            log.debug("replan %s: %s", vid, result)

    def _timing(self, kind: str) -> SpliceTiming:
        """``replanner.latency.splice(kind, now, Ts, speedup)`` with the monitor's quantile and
        margin: the splice step and the wall deadline of the replan started now."""
        return self.latency.splice(kind, self._now(), self.ts, self.speedup,
                                   q=self.options.latency_quantile,
                                   margin=self.options.latency_margin)

    def _single_inner(self, trig: _Trigger) -> str:
        vid = trig.vehicle
        timing = self._timing("single")
        wall0 = time.perf_counter()
        k_s = timing.splice_step
        meas = self._measured(vid)
        if meas is None:
            return "no_state"
        with self._lock:
            flown_ref = self.references[vid]
        state = self._predict(meas[0], flown_ref, timing.splice_time)
        with self._lock:
            refs = dict(self.references)
            if trig.resume and vid in self._resume:
                refs[vid] = self._resume[vid]
            versions = dict(self.versions)
            route = list(self.routes[vid])
            others = [v for v in self.mission.vehicle_ids if v != vid and v not in self.lost]
            obstacles = dict(self.lost_positions)
        done = set(self.tracker.done())
        req = ReplanRequest(vid, state, k_s, refs, route, done, others=others,
                            obstacles=obstacles, deadline=timing.deadline)
        res = self.replanner.replan(req)
        in_hand = time.perf_counter()
        self.latency.observe("single", in_hand - wall0, res.hit_deadline)
        trig.fields.update(deadline_slack=timing.deadline - in_hand, lead=timing.lead)
        return self._commit_single(trig, res, versions)

    def _predict(self, st: DroneState, ref: VehicleTrajectory, t_s: float) -> DroneState:
        """The drone's state at the splice time ``t_s``. Until then the flight still streams
        ``ref``, which the autopilot tracks: the tracking error e = p − p* (and ė) decays as a
        critically damped closed loop of natural frequency ω (``predict_omega``; PX4's
        position P 0.95 × velocity P 1.8 give ω ≈ 1.3 rad/s):

            e(t) = (e₀ + (ė₀ + ω e₀) τ) e^(−ωτ),   τ = t − t₀,

        and p(t_s) = p*(t_s) + e, v = v* + ė, a = a* + ë. A straight extrapolation
        p + v τ + a τ²/2 of a drone a gust is pushing would put the replan's start metres
        beyond where the controller brings it back (``predict_omega`` 0: that extrapolation)."""
        omega = self.options.predict_omega
        if omega <= 0 or not math.isfinite(st.t):
            return st.predict(t_s)
        p0, v0, a0, _ = ref.sample(st.t)
        p1, v1, a1, _ = ref.sample(t_s)
        e0 = st.p - p0
        de0 = st.v - v0
        tau = max(0.0, t_s - st.t)
        b = de0 + omega * e0
        decay = math.exp(-omega * tau)
        e = (e0 + b * tau) * decay
        de = (de0 - omega * b * tau) * decay
        dde = (-omega * (b + de0) + omega * omega * b * tau) * decay
        return DroneState(p1 + e, v1 + de, a1 + dde, t_s)

    def _commit_single(self, trig: _Trigger, res: ReplanResult,
                       versions: Mapping[str, int]) -> str:
        vid = trig.vehicle
        ts = self.ts
        with self._lock:
            if vid in self.lost or self._fleet_pending:
                self._record(trig, "superseded", None, res, None, "a reassignment is under way")
                return "superseded"
            changed = [o for o, ver in versions.items()
                       if o != vid and self.versions.get(o) != ver]
            if changed and res.accepted:
                others = {o: self.references[o].p for o in self.mission.vehicle_ids
                          if o != vid and o not in self.lost}
                others.update({o: p[None] for o, p in self.lost_positions.items()})
                k_e = int(round(res.rejoin_time / ts)) if res.rejoin_time else \
                    len(res.trajectory.t) - 1
                ok, _ = self.replanner.check_safety(vid, res.trajectory.p[res.splice_step:k_e + 1],
                                                    res.splice_step, others)
                if not ok:
                    self._quiet_until[vid] = -math.inf
                    self._record(trig, "conflict", None, res, None,
                                 f"{', '.join(changed)} replanned meanwhile")
                    return "conflict"
            if not self._flying_mission(vid):
                self._record(trig, "aborted", None, res, None,
                             "the executor is holding or landing the vehicle")
                return "aborted"
            if res.result == "hold" and not trig.resume and \
                    math.isfinite(trig.deviation) and trig.deviation <= self.threshold:
                # a forecast trigger: the drone follows its plan within η. Its plan (checked
                # safe against the others') flown late beats a hold, which gives up the
                # drone's tasks and its home hold for good
                self._quiet_until[vid] = trig.t_mission + self.options.forecast_cooldown
                self._record(trig, "kept", None, res, None,
                             f"{vid}: keeps its plan ({trig.deviation:.2f} m off it, within η "
                             f"= {self.threshold:.2f} m; no correction passed the checks)")
                return "kept"
            try:
                self.flight.splice(vid, res.trajectory, res.splice_time)
            except ValueError as exc:
                if not self._flying_mission(vid):
                    self._record(trig, "aborted", None, res, None, str(exc))
                    return "aborted"
                self._quiet_until[vid] = -math.inf
                self._record(trig, "late", None, res, None, str(exc))
                log.info("replan %s too late: %s", vid, exc)
                return "late"
            if res.result == "hold":
                self._resume.setdefault(vid, self.references[vid])
                self._quiet_until[vid] = res.splice_time + self.options.hold_retry
            else:
                self._resume.pop(vid, None)
                self._quiet_until[vid] = res.splice_time + self.options.settle
            if res.result == "rejoined" and res.rejoin_time and self.options.settle_check > 0:
                self._settle_at[vid] = res.rejoin_time + self.options.settle_check
            else:
                self._settle_at.pop(vid, None)
            self.references[vid] = res.trajectory
            if res.visits is not None:
                self.routes[vid] = route_units(res.visits)
            self.plan_version += 1
            version = self.versions[vid] = self.plan_version
        latency = time.perf_counter() - trig.wall
        self._publish_plan(vid, res.trajectory, version, f"replan: {trig.reason}")
        self._record(trig, res.result, latency, res, version, res.message)
        return res.result

    def _record(self, trig: _Trigger, result: str, latency: float | None,
                res: ReplanResult | None, version: int | None, message: str) -> None:
        lat = latency if latency is not None else time.perf_counter() - trig.wall
        rho = res.robustness if res is not None and math.isfinite(res.robustness) else None
        rec = ReplanRecord(trig.vehicle, trig.reason, trig.deviation, trig.t_mission, result,
                           lat, res.splice_time if res is not None else None, rho, version,
                           message)
        with self._lock:
            self.records.append(rec)
        level = "warning" if result in ("hold", "rest_of_mission", "late", "conflict") else "info"
        fields: dict[str, Any] = {
            "deviation": trig.deviation, "latency": lat, "result": result, "robustness": rho,
            "trigger": trig.reason, "t_trigger": trig.t_mission, "plan_version": version,
            "expected_latency": self.latency.expected("single",
                                                      self.options.latency_quantile),
            **trig.fields,
        }
        if res is not None:
            fields.update(solve_time=res.solve_time, replan_time=res.total_time,
                          splice_time=res.splice_time, rejoin_time=res.rejoin_time,
                          window_tasks=list(res.tasks), attempts=list(res.attempts),
                          safety_min=min(res.safety.values()) if res.safety else None,
                          method=res.method, hit_deadline=res.hit_deadline,
                          recovering=dict(res.recovering),
                          limits=res.limits.model_dump() if res.limits is not None else None)
        text = f"{trig.vehicle}: replan ({trig.reason}): {result}" + (
            f" — {message}" if message else "")
        self._event("replan", text, level=level, vehicle=trig.vehicle, **fields)

