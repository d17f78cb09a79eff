"""PX4's failsafes and geofence action for the PX4 flavour (``commander/failsafe``,
``navigator/geofence``): auto-disarm, offboard loss, GCS link loss, battery, the breach action.
"""

from __future__ import annotations

import logging

log = logging.getLogger("sitl_mock.px4")

OFFBOARD_LOSS_LATENCY = 0.3  # s, detection and failsafe-selection delay of PX4's commander


class PX4SafetyMixin:
    """Failsafes and geofence (part of :class:`sitl_mock.px4.PX4Autopilot`)."""

    # ------------------------------------------------------------------ failsafes
    def _failsafe(self, reason: str, action: str) -> None:
        """Apply a failsafe action: a mode, or 'terminate' / 'disarm' (motors off)."""
        self.failsafe = reason
        log.warning("sys %d failsafe: %s -> %s", self.cfg.sysid, reason, action)
        self.statustext(2, "Failsafe activated")
        if action in ("TERMINATE", "DISARM"):
            self.disarm("failsafe: " + reason)
            return
        if action == "HOLD":
            self._enter_hold(reason)
        else:
            self.set_mode(action, reason)

    def failsafes(self, t: float) -> None:
        # auto disarm: landed (preflight or after landing)
        if self.landed:
            limit = self.p("COM_DISARM_LAND") if self.flew_since_arming \
                else self.p("COM_DISARM_PRFLT")
            since = self.landed_since if self.flew_since_arming else self.armed_at
            if limit > 0 and t - since >= limit and not self.takeoff_pending():
                self.disarm("auto disarm: landed")
                return
        # offboard loss: the COM_OBL_RC_ACT mode fallback (cannot be deferred). Real PX4
        # switched 1.2-1.5 s after the last setpoint with COM_OF_LOSS_T 1.0: the
        # loss flag and the failsafe state machine add ~0.3 s (OFFBOARD_LOSS_LATENCY).
        if self.mode == "OFFBOARD" and \
                t - self.sp_last > self.p("COM_OF_LOSS_T") + OFFBOARD_LOSS_LATENCY:
            # failsafe.cpp fromOffboardLossActParam: 2 is Stabilized
            action = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "RTL", 4: "LAND", 5: "HOLD",
                      6: "TERMINATE", 7: "DISARM"}.get(int(self.p("COM_OBL_RC_ACT")), "POSCTL")
            self._failsafe("offboard signal lost", action)
        # GCS link loss: deferred by COM_FAIL_ACT_T (Hold meanwhile)
        act = int(self.p("NAV_DLL_ACT"))
        if self.gcs_last_heartbeat is not None and not self._gcs_loss_done and not self.landed \
                and act != 0 and self.mode != "LAND":
            if t - self.gcs_last_heartbeat > self.p("COM_DL_LOSS_T"):
                self._gcs_loss_done = True
                action = {1: "HOLD", 2: "RTL", 3: "LAND", 5: "TERMINATE", 6: "DISARM"}.get(
                    act, "RTL")
                delay = self.p("COM_FAIL_ACT_T")
                if action != "HOLD" and delay > 0:
                    self.failsafe = "no connection to ground station"
                    self.statustext(2, f"Failsafe activated: entering Hold for {delay:.0f} "
                                       "seconds")
                    self._enter_hold("gcs")
                    self._dll_hold_since = t
                    self._dll_action = action
                else:
                    self._failsafe("no connection to ground station", action)
        if self._dll_hold_since is not None:
            if self.mode != "HOLD":
                self._dll_hold_since = None
            elif t - self._dll_hold_since >= self.p("COM_FAIL_ACT_T"):
                self._dll_hold_since = None
                self._failsafe("no connection to ground station", self._dll_action)
        # battery
        if not self.landed:
            act = int(self.p("COM_LOW_BAT_ACT"))
            if not self._bat_emerg_done and self.battery <= self.p("BAT_EMERGEN_THR"):
                self._bat_emerg_done = self._bat_crit_done = self._bat_low_done = True
                self.statustext(0, "Emergency battery level, land immediately")
                if act in (2, 3) and self.mode != "LAND":
                    self._failsafe("battery emergency", "LAND")
            elif not self._bat_crit_done and self.battery <= self.p("BAT_CRIT_THR"):
                self._bat_crit_done = self._bat_low_done = True
                self.statustext(2, "Critical battery level, land now")
                if act == 3 and self.mode not in ("LAND", "RTL"):
                    self._failsafe("battery critical", "RTL")
                elif act == 2 and self.mode != "LAND":
                    self._failsafe("battery critical", "LAND")
            elif not self._bat_low_done and self.battery <= self.p("BAT_LOW_THR"):
                self._bat_low_done = True
                self.statustext(4, "Low battery level, return advised")

    # ------------------------------------------------------------------ geofence
    def fence_limits(self) -> tuple[bool, float | None, float | None]:
        alt = self.p("GF_MAX_VER_DIST")
        hor = self.p("GF_MAX_HOR_DIST")
        on = int(self.p("GF_ACTION")) != 0 and (not self.fence.empty or alt > 0 or hor > 0)
        return on, (alt if alt > 0 else None), (hor if hor > 0 else None)

    def on_fence_breach(self, new: set[str]) -> None:
        act = int(self.p("GF_ACTION"))
        if act == 1:
            self.statustext(4, "Failsafe warning: geofence breach")
            return
        action = {2: "HOLD", 3: "RTL", 4: "TERMINATE", 5: "LAND"}.get(act)
        if action is not None:
            self._failsafe("geofence breach", action)
