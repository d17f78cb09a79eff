"""Attrition: a vehicle marked lost, its tasks reassigned to the survivors."""


from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping

import numpy as np

from executor.monitor.options import (
    ReplanRecord,
    _Trigger,
)
from planning.replan import (
    AttritionRequest,
    AttritionResult,
    reference_state,
)

log = logging.getLogger(__name__)


class _Reassignment:
    """Losses and reassignments (a part of :class:`Monitor`)."""

    # ---- attrition -----------------------------------------------------------------------------
    def _lose(self, vid: str, reason: str) -> None:
        """Mark ``vid`` lost (once): bus + flight log, stop streaming to it, reassign."""
        with self._lock:
            if vid in self.lost:
                return
            self.lost[vid] = reason
            meas = self._measured(vid)
            if meas is not None:
                self.lost_positions[vid] = meas[0].p
            self._resume.pop(vid, None)
        now = self._now()
        if vid not in getattr(self.flight, "lost", {}):
            # stop streaming to it (it is not landed with the others); event vehicle_lost
            release = getattr(self.flight, "release", None)
            if release is not None:
                release(vid, reason, kind="vehicle_lost")
            else:
                self.flight._release(vid, reason, kind="vehicle_lost")
        else:  # the flight released it already (failsafe, takeover): say it is lost
            self._event("vehicle_lost", f"{vid}: {reason}", level="error", vehicle=vid,
                        reason=reason)
        log.info("monitor: %s lost at t=%.2f s: %s", vid, now, reason)
        if getattr(self.flight, "aborting", False):
            return  # everything is being brought down: nothing to reassign
        if self.options.replan and math.isfinite(now) and now < self.mission.horizon:
            with self._lock:
                self._fleet_pending += 1
            try:
                self._fleet.submit(self._reassign, vid, reason, time.perf_counter(), now)
            except RuntimeError:
                with self._lock:
                    self._fleet_pending -= 1
        else:
            self._report_unserved(vid, "replanning is off" if not self.options.replan
                                  else "the mission is over")

    def _report_unserved(self, vid: str, reason: str) -> None:
        done = self.tracker.done()
        left = [u for u in self.routes.get(vid, []) if u not in done]
        if left:
            self._event("tasks_dropped", f"{vid}: dropped {', '.join(left)}: {reason}",
                        level="warning", vehicle=vid, tasks=left,
                        reasons=dict.fromkeys(left, reason))

    def _reassign(self, vid: str, reason: str, wall0: float, t_lost: float) -> None:
        try:
            self._reassign_inner(vid, reason, wall0, t_lost)
        except Exception:  # noqa: BLE001
            log.exception("reassignment after losing %s failed", vid)
            self._report_unserved(vid, "the reassignment failed")
        finally:
            with self._lock:
                self._fleet_pending -= 1

    def _reassign_inner(self, vid: str, reason: str, wall0: float, t_lost: float) -> None:
        deadline = time.perf_counter() + 2.0
        while time.perf_counter() < deadline:  # let running single-drone replans finish
            with self._lock:
                if not self._busy:
                    break
            time.sleep(0.005)
        trig = _Trigger(vid, math.nan, t_lost, wall0, f"vehicle_lost {vid}: {reason}")
        for _attempt in range(2):
            timing = self._timing("attrition")
            wall0 = time.perf_counter()
            k_s = timing.splice_step
            with self._lock:
                survivors = [v for v in self.mission.vehicle_ids if v not in self.lost]
                refs = {v: self.references[v] for v in survivors}
                lost = dict(self.lost_positions)
                for lv in self.lost:
                    lost.setdefault(lv, np.full(3, np.nan))
            lost = {k: p for k, p in lost.items() if np.all(np.isfinite(p))}
            if not survivors or k_s >= self.mission.timing.steps - self.replanner.n_home:
                self._report_unserved(vid, "no drone or no time left to take over its tasks")
                return
            states = {s: reference_state(refs[s], k_s) for s in survivors}
            done = set(self.tracker.done())
            res = self.replanner.reassign(AttritionRequest(lost, survivors, states, k_s, refs,
                                                           done, deadline=timing.deadline))
            in_hand = time.perf_counter()
            self.latency.observe("attrition", in_hand - wall0, res.hit_deadline)
            trig.fields.update(deadline_slack=timing.deadline - in_hand, lead=timing.lead)
            if not res.accepted:
                self._record_attrition(trig, res, None, "failed")
                self._report_dropped(vid, res, accepted=False)
                return
            if self._commit_attrition(trig, res):
                self._report_dropped(vid, res, accepted=True)
                return
        self._report_unserved(vid, "the reassignment was too slow for the mission clock")

    def _commit_attrition(self, trig: _Trigger, res: AttritionResult) -> bool:
        ts = self.ts
        with self._lock:
            k_splice = res.splice_step
            now = self._now()
            if now > k_splice * ts - 0.5 * ts:
                # late: splice later if the new plans are still next to the old references
                k_late = int(math.ceil(now / ts)) + 2
                gap = max((float(np.linalg.norm(traj.p[k_late] - self.references[s].p[k_late]))
                           for s, traj in res.trajectories.items()
                           if k_late < len(traj.t) and k_late < len(self.references[s].t)),
                          default=math.inf)
                if gap > self.options.late_tolerance:
                    self._record_attrition(trig, res, None, "late")
                    return False
                log.info("reassignment %.2f s late: spliced at t=%.2f s (gap %.3f m)",
                         now - k_splice * ts, k_late * ts, gap)
                k_splice = k_late
            versions: dict[str, int] = {}
            chosen = self._changed_survivors(res, k_splice)
            for s, traj in res.trajectories.items():
                if s in self.lost or s not in chosen:
                    continue
                try:
                    self.flight.splice(s, traj, k_splice * ts)
                except ValueError as exc:
                    log.info("reassignment splice of %s failed: %s", s, exc)
                    continue
                self.references[s] = traj
                self.routes[s] = list(res.routes.get(s, []))
                self._resume.pop(s, None)
                self._quiet_until[s] = k_splice * ts + self.options.settle
                self._settle_at.pop(s, None)
                self.plan_version += 1
                versions[s] = self.versions[s] = self.plan_version
            self.routes[trig.vehicle] = []
        for s, version in versions.items():
            self._publish_plan(s, res.trajectories[s], version, f"replan: {trig.reason}")
        if not versions:
            # nobody's tasks changed: every survivor flies on its own reference
            self._record_attrition(trig, res, None, "unchanged")
            return True
        self._record_attrition(trig, res, versions, "reassigned")
        return True

    def _changed_survivors(self, res: AttritionResult, k_splice: int) -> set[str]:
        """The survivors whose trajectory the reassignment replaces: those whose tasks left
        changed (a task given to them or taken from them), none when nobody's did. The others
        keep their references, so each changed one's new samples are checked (exact ws/obs/dis)
        against the references kept, the other new ones and the lost drones' last positions;
        if one fails, every survivor takes its new trajectory (they were planned together).
        Called with the lock held."""
        done = set(self.tracker.done())
        changed = set()
        for s in res.trajectories:
            if s in self.lost:
                continue
            before = {u for u in self.routes.get(s, []) if u not in done}
            after = {u for u in res.routes.get(s, []) if u not in done}
            if before != after:
                changed.add(s)
        if not changed:
            return set()
        kept = [s for s in res.trajectories if s not in changed and s not in self.lost]
        if not kept:
            return changed
        for s in sorted(changed):
            others: dict[str, np.ndarray] = {o: self.references[o].p for o in kept}
            others.update({o: res.trajectories[o].p for o in changed if o != s})
            others.update({o: p[None] for o, p in self.lost_positions.items()})
            traj = res.trajectories[s]
            ok, safety = self.replanner.check_safety(s, traj.p[k_splice:], k_splice, others)
            if not ok:
                log.info("reassignment: %s's new trajectory is unsafe against the kept ones "
                         "(%s): every survivor takes its new trajectory", s,
                         min(safety.items(), key=lambda kv: kv[1]) if safety else "no specs")
                return {s for s in res.trajectories if s not in self.lost}
        return changed

    def _record_attrition(self, trig: _Trigger, res: AttritionResult,
                          versions: Mapping[str, int] | None, result: str) -> None:
        lat = time.perf_counter() - trig.wall
        rho = res.robustness if math.isfinite(res.robustness) else None
        for s in (versions or {None: None}):
            vehicle = s or trig.vehicle
            version = versions.get(s) if versions and s else None
            rec = ReplanRecord(vehicle, trig.reason, None, trig.t_mission, result, lat,
                               res.splice_step * self.ts, rho, version, res.message)
            with self._lock:
                self.records.append(rec)
            self._event(
                "replan", f"{vehicle}: replan ({trig.reason}): {result} — {res.message}",
                level="info" if result in ("reassigned", "unchanged") else "warning",
                vehicle=vehicle,
                deviation=None, latency=lat, result=result, robustness=rho,
                trigger=trig.reason, t_trigger=trig.t_mission, plan_version=version,
                splice_time=res.splice_step * self.ts, milp_time=res.milp_time,
                build_time=res.build_time, solve_time=res.solve_time,
                replan_time=res.total_time, tasks=sorted(res.remaining),
                route=list(res.routes.get(vehicle, [])) if s else None,
                at_risk=res.at_risk, method=res.method, hit_deadline=res.hit_deadline,
                expected_latency=self.latency.expected("attrition",
                                                       self.options.latency_quantile),
                **trig.fields)

    def _report_dropped(self, vid: str, res: AttritionResult, accepted: bool) -> None:
        if accepted:
            dropped = dict(res.dropped)
        else:
            done = self.tracker.done()
            left = [u for u in self.routes.get(vid, []) if u not in done] or list(res.dropped)
            dropped = {u: res.dropped.get(u, res.message) for u in left}
        if dropped:
            self._event("tasks_dropped",
                        f"{vid} lost: dropped " + "; ".join(f"{u} ({r})"
                                                            for u, r in dropped.items()),
                        level="warning", vehicle=vid, tasks=sorted(dropped), reasons=dropped)
        if res.at_risk:
            log.warning("reassignment: not satisfied by the new plan: %s", res.at_risk)


