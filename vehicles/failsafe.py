"""The autopilot's own link-loss failsafe: what it does when the ground station falls silent.

Stock PX4 and ArduCopter ship with **no** ground-station-loss failsafe: PX4 ``NAV_DLL_ACT`` 0
and ArduCopter ``FS_GCS_ENABLE`` 0. A vehicle under offboard/guided control whose ground
station dies then does only this:

* PX4: the setpoints stop, and after ``COM_OF_LOSS_T`` (1 s) the offboard-loss fallback
  ``COM_OBL_RC_ACT`` takes over — 0 Position mode by default, which without an RC holds and
  slowly descends (measured on PX4 SIH) — and nothing else happens; with
  ``NAV_DLL_ACT`` set, ``COM_DL_LOSS_T`` (10 s) without a GCS heartbeat starts that action too
  (after ``COM_FAIL_ACT_T`` in Hold), except while landing (PX4 ``Failsafe::checkStateAndMode``
  ignores GCS loss in AUTO_LAND).
* ArduCopter: GUIDED targets with velocity stop after ``GUID_TIMEOUT`` (3 s) and the vehicle
  holds where it is, for as long as its battery lasts; with ``FS_GCS_ENABLE`` set,
  ``FS_GCS_TIMEOUT`` (5 s) without a heartbeat from the GCS (system id ``MAV_GCS_SYSID``,
  255) starts that action (``Copter::failsafe_gcs_on_event``), unless ``FS_OPTIONS`` says to
  continue — bit 3 (8) a landing in progress, bit 4 (16, the default since 4.1) "pilot
  controlled" modes, which include BRAKE and LOITER.

:meth:`vehicles.driver.VehicleDriver.read_link_failsafe` reads it (a :class:`LinkLossFailsafe`
with a sentence per parameter saying what its value does), and
:meth:`~vehicles.driver.VehicleDriver.set_link_failsafe` sets the flavour's parameters for one
of the actions of :data:`LINK_LOSS_ACTIONS`, returning a :class:`FailsafeChange` whose
``previous`` values :meth:`~vehicles.driver.VehicleDriver.restore_parameters` puts back after
the flight. The per-flavour parameter meanings are in :mod:`vehicles.autopilots.px4` and
:mod:`vehicles.autopilots.ardupilot`; the flight decides the policy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

#: what :meth:`VehicleDriver.set_link_failsafe` can ask the autopilot to do on its own when the
#: ground station is lost: hold position (PX4 Hold, ArduPilot Brake), return home, land
LINK_LOSS_ACTIONS = ("hold", "rtl", "land")


@dataclass(frozen=True)
class LinkLossFailsafe:
    """A vehicle's link-loss failsafe as read from its parameters.

    ``gcs_loss_action``: what the autopilot does after ``gcs_loss_timeout`` s without the
    ground station's heartbeat (``"none"``: nothing — the stock setting); ``offboard_loss_action``
    and ``offboard_loss_timeout``: what it does when the setpoint stream stops (PX4
    ``COM_OBL_RC_ACT`` after ``COM_OF_LOSS_T``; ArduPilot: ``"hold"`` after ``GUID_TIMEOUT``,
    GUIDED stops and stays). ``parameters``: the raw values; ``meanings``: parameter -> what
    its value does, in words. Action names: ``none``, ``hold``, ``rtl``, ``smart_rtl``, ``land``,
    ``terminate``, ``disarm`` (PX4's offboard fallbacks also ``position``, ``altitude``,
    ``stabilized``).
    """

    autopilot: str
    gcs_loss_action: str
    gcs_loss_timeout: float
    offboard_loss_action: str
    offboard_loss_timeout: float
    parameters: dict[str, float] = field(default_factory=dict)
    meanings: dict[str, str] = field(default_factory=dict)
    #: modes in which the autopilot ignores the loss of the ground station (PX4: landing;
    #: ArduPilot: a landing with FS_OPTIONS bit 3, the "pilot controlled" modes — BRAKE and
    #: LOITER among them — with bit 4)
    ignored_in: tuple[str, ...] = ()

    @property
    def gcs_loss_enabled(self) -> bool:
        """The autopilot acts by itself when the ground station falls silent."""
        return self.gcs_loss_action != "none"

    def describe(self) -> str:
        """One line: ``"GCS loss: land after 10 s (NAV_DLL_ACT 3); setpoints lost: land after
        1 s (COM_OBL_RC_ACT 4)"``."""
        gcs = (f"{self.gcs_loss_action} after {self.gcs_loss_timeout:g} s"
               if self.gcs_loss_enabled else "nothing (no GCS-loss failsafe)")
        params = ", ".join(f"{k} {_fmt(v)}" for k, v in self.parameters.items())
        return (f"GCS loss: {gcs}; setpoints lost: {self.offboard_loss_action} after "
                f"{self.offboard_loss_timeout:g} s ({params})")

    def explain(self) -> list[str]:
        """One line per parameter: ``"NAV_DLL_ACT = 0: disabled — ..."``."""
        return [f"{name} = {_fmt(self.parameters[name])}: {text}"
                for name, text in self.meanings.items() if name in self.parameters]

    def as_dict(self) -> dict[str, Any]:
        return {"autopilot": self.autopilot, "gcs_loss_action": self.gcs_loss_action,
                "gcs_loss_timeout": self.gcs_loss_timeout,
                "offboard_loss_action": self.offboard_loss_action,
                "offboard_loss_timeout": self.offboard_loss_timeout,
                "parameters": dict(self.parameters), "meanings": dict(self.meanings),
                "ignored_in": list(self.ignored_in)}


@dataclass(frozen=True)
class FailsafeChange:
    """What :meth:`VehicleDriver.set_link_failsafe` did: ``previous`` holds the values the
    changed parameters had before (give them to ``restore_parameters`` after the flight),
    ``now`` the failsafe read back after the change."""

    previous: dict[str, float]
    now: LinkLossFailsafe

    @property
    def changed(self) -> bool:
        return any(self.now.parameters.get(k) != v for k, v in self.previous.items())


def _fmt(value: float) -> str:
    return f"{int(value)}" if float(value).is_integer() else f"{value:g}"
