"""ArduCopter's failsafes and geofence for the ArduPilot flavour (``ArduCopter/events.cpp``,
``failsafe.cpp``, ``fence.cpp``, ``AC_Fence``): the GCS failsafe, the EKF and battery failsafes,
the fences and the breach actions, DO_FENCE_ENABLE.
"""

from __future__ import annotations

import logging
import math

log = logging.getLogger("sitl_mock.ardupilot")

BRAKE_DECEL = 7.5  # m/s^2, BRAKE_MODE_DECEL_RATE 750 cm/s/s
BRAKE_SPEED_Z = 2.5  # m/s, BRAKE_MODE_SPEED_Z 250 cm/s
FENCE_GIVE_UP_M = 100.0
FENCE_MANUAL_RECOVERY_S = 10.0  # AC_FENCE_MANUAL_RECOVERY_TIME_MIN
#: FS_OPTIONS bits the GCS failsafe looks at (ArduCopter Copter::FailsafeOption)
FS_OPTION_CONTINUE_LANDING = 8
FS_OPTION_PILOT_CONTROL = 16
#: modes whose is_autopilot() is false: "pilot controlled" for FS_OPTIONS bit 4 (mode.h)
PILOT_CONTROLLED_MODES = ("STABILIZE", "ALT_HOLD", "LOITER", "POSHOLD", "BRAKE")


class ArduPilotSafetyMixin:
    """Failsafes and geofence (part of :class:`sitl_mock.ardupilot.ArduPilotAutopilot`).

    After a breach the action's mode (BRAKE for FENCE_ACTION 4) stays until the ground station
    changes mode: ArduPilot keeps no timer. Every mode change while a fence is breached (the
    breach action's own included) starts AC_Fence's "manual recovery": for 10 s new breaches
    are recorded but not acted on. GUIDED may be entered outside the fence; its position
    targets outside are refused (``check_destination_within_fence``), those inside taken.
    "Fence breach cleared" when the vehicle is back inside.
    """

    _fence_recovery_until = -math.inf

    def fence_mode_changed(self) -> None:
        """``Copter::set_mode``: a mode change during a breach starts the manual recovery."""
        if int(self.p("FENCE_ACTION")) != 0 and self.fence_breaches:
            self._fence_recovery_until = self.sim_time + FENCE_MANUAL_RECOVERY_S
            self.statustext(6, "Manual recovery started")

    def fence_breach_suppressed(self) -> bool:
        return self.sim_time < self._fence_recovery_until

    def on_fence_clear(self) -> None:
        if not self.landed:
            self.statustext(5, "Fence breach cleared")

    def _on_param_change(self, name: str, value: float) -> None:
        if name == "SIM_SHOVE_TIME" and value > 0 and not self._shove_from_param:
            self._shove_from_param = True
            self.start_shove((self.p("SIM_SHOVE_X"), self.p("SIM_SHOVE_Y"),
                              self.p("SIM_SHOVE_Z")), value / 1000.0, body=True)
        self.apply_params()

    _shove_from_param = False

    def on_shove_end(self) -> None:
        if self._shove_from_param:
            self._shove_from_param = False
            self.params.set("SIM_SHOVE_TIME", 0)

    def _cmd_fence_enable(self, p: tuple, frame):
        v = int(round(p[0]))
        if v not in (0, 1, 2):
            return self.dialect.MAV_RESULT_DENIED, None
        if v != 2:
            self._fence_enabled_cmd = bool(v)
        return self.dialect.MAV_RESULT_ACCEPTED, None


    # ------------------------------------------------------------------ failsafes
    def _failsafe(self, reason: str, mode: str, text: str) -> None:
        self.failsafe = reason
        log.warning("sys %d failsafe: %s -> %s", self.cfg.sysid, reason, mode)
        self.statustext(2, text)
        self.set_mode(mode, reason)

    def failsafes(self, t: float) -> None:
        if self.landed:
            limit = 1.0 if self.mode in ("LAND", "RTL") and self.flew_since_arming \
                else float(self.p("DISARM_DELAY"))
            since = max(self.landed_since, self.armed_at)
            if limit > 0 and t - since >= limit and not self.takeoff_pending():
                self.disarm("auto disarm: landed")
                return
        self._gcs_failsafe_check(t)
        # EKF failsafe (FS_EKF_ACTION 1: Land) after a second of bad estimate in the air
        if self.estimate_bad and not self.landed and not self._ekf_fs_done:
            if self._ekf_bad_since is None:
                self._ekf_bad_since = t
            elif t - self._ekf_bad_since >= 1.0 and int(self.p("FS_EKF_ACTION")) != 0:
                self._ekf_fs_done = True
                self._failsafe("EKF failure", "LAND", "EKF Failsafe: changed to LAND Mode")
        elif not self.estimate_bad:
            self._ekf_bad_since = None
        # battery failsafe on remaining capacity (BATT_LOW_MAH / BATT_CRT_MAH)
        if not self.landed:
            remaining = self.battery * self.p("BATT_CAPACITY")
            crt, low = self.p("BATT_CRT_MAH"), self.p("BATT_LOW_MAH")
            acts = {1: "LAND", 2: "RTL", 3: "RTL", 4: "RTL", 5: "LAND"}
            if not self._bat_crit_done and crt > 0 and remaining <= crt:
                self._bat_crit_done = self._bat_low_done = True
                act = acts.get(int(self.p("BATT_FS_CRT_ACT")))
                if act and self.mode != "LAND":
                    self._failsafe("battery critical", act, "Battery 1 is critical")
            elif not self._bat_low_done and low > 0 and remaining <= low:
                self._bat_low_done = True
                act = acts.get(int(self.p("BATT_FS_LOW_ACT")))
                if act and self.mode not in ("LAND", "RTL"):
                    self._failsafe("low battery", act, "Battery 1 is low")

    def _gcs_failsafe_check(self, t: float) -> None:
        """``Copter::failsafe_gcs_check``: FS_GCS_TIMEOUT without a heartbeat from the GCS
        (MAV_GCS_SYSID) starts the failsafe once; a heartbeat again clears it."""
        if not int(self.p("FS_GCS_ENABLE")) or self.gcs_last_heartbeat is None:
            return
        lost = t - self.gcs_last_heartbeat > self.p("FS_GCS_TIMEOUT")
        if lost and not self._gcs_loss_done:
            self._gcs_loss_done = True
            self._gcs_failsafe_on()
        elif not lost and self._gcs_loss_done:
            self._gcs_loss_done = False
            self.statustext(4, "GCS Failsafe Cleared")

    def _gcs_failsafe_on(self) -> None:
        """``Copter::failsafe_gcs_on_event``: the FS_GCS_ENABLE action, unless landed (disarm)
        or FS_OPTIONS says to continue (bit 3 landing, bit 4 pilot controlled modes)."""
        enable = int(self.p("FS_GCS_ENABLE"))
        options = int(self.p("FS_OPTIONS"))
        reason = "no connection to ground station"
        if self.landed:
            self.statustext(4, "GCS Failsafe - Disarming")
            self.disarm("failsafe: " + reason)
            return
        landing = self.mode == "LAND" or (self.mode == "RTL" and self.rtl_stage == "descend")
        if landing and options & FS_OPTION_CONTINUE_LANDING:
            self.statustext(4, "GCS Failsafe - Continuing Landing")
            return
        if options & FS_OPTION_PILOT_CONTROL and self.mode in PILOT_CONTROLLED_MODES:
            self.statustext(4, "GCS Failsafe - Continuing Pilot Control")
            return
        # 1, 2 RTL; 3 SmartRTL or RTL; 4 SmartRTL or Land; 5 Land; 6 DO_LAND_START or RTL;
        # 7 Brake or Land; anything else RTL (no SmartRTL path or mission here)
        mode = {4: "LAND", 5: "LAND", 7: "BRAKE"}.get(enable, "RTL")
        if mode == self.mode:
            return
        self._failsafe(reason, mode, "GCS Failsafe")

    def accepts_gcs_heartbeat(self, sysid: int) -> bool:
        # the GCS failsafe follows the heartbeat of MAV_GCS_SYSID only (GCS_MAVLINK
        # sysid_mygcs_seen)
        return sysid == int(self.p("MAV_GCS_SYSID"))

    # ------------------------------------------------------------------ geofence
    def fence_limits(self) -> tuple[bool, float | None, float | None]:
        enabled = bool(int(self.p("FENCE_ENABLE")))
        if self._fence_enabled_cmd is not None:
            enabled = self._fence_enabled_cmd
        if not enabled:
            return False, None, None
        types = int(self.p("FENCE_TYPE"))
        alt = self.p("FENCE_ALT_MAX") if types & 1 else None
        hor = self.p("FENCE_RADIUS") if types & 2 else None
        return True, alt, hor

    def fence_breached_at(self, n: float, e: float, z: float) -> set[str]:
        on, alt_max, radius = self.fence_limits()
        out: set[str] = set()
        if not on:
            return out
        if int(self.p("FENCE_TYPE")) & 4 and not self.fence.empty and self.fence.breached(n, e):
            out.add("polygon")
        if alt_max is not None and -z - self.home_up > alt_max:  # above home, as now
            out.add("alt")
        if radius is not None and math.hypot(n, e) > radius:
            out.add("circle")
        return out

    def on_fence_breach(self, new: set[str]) -> None:
        names = [n for k, n in (("alt", "Max Alt"), ("circle", "Circle"),
                                ("polygon", "Polygon")) if k in new]
        text = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
        self.statustext(5, f"{text} fence{'s' if len(names) > 1 else ''} breached")
        act = int(self.p("FENCE_ACTION"))
        if act == 0:
            return
        self.failsafe = "fence breach"
        e = self.est
        far = self.fence.distance_outside(e.x, e.y) > FENCE_GIVE_UP_M
        if far or act in (2, 5):
            self.set_mode("LAND", "fence breach")
        elif act == 4:
            self.set_mode("BRAKE", "fence breach")
        else:
            self.set_mode("RTL", "fence breach")
