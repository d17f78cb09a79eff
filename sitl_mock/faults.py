"""Disturbances and faults: a schedule of timed events from YAML or CLI flags.

Times (``at``) are simulated seconds since the vehicle was first armed (``clock: arming``, the
default) or since boot (``clock: boot``), set for the whole file or per event. Vectors are given
either as ``ned: [n, e, d]`` or ``enu: [e, n, u]`` (metres or m/s); the file's schema, checked
field by field in one-line errors, is :mod:`sitl_mock.fault_schema`. Kinds:

=============  ==============================================================================
wind           steady air velocity (the direction the air moves *towards*), ``ned``/``enu`` or
               ``speed`` + ``bearing_deg``; optional ``turbulence`` (m/s std, Gauss-Markov with
               2 s correlation) and ``duration`` (default: until the next wind event)
gust           discrete 1-cosine gust w(t) = A/2 (1 - cos(2 pi t / T)), ``bearing_deg``
               (towards, clockwise from north), ``magnitude`` A (m/s), ``duration`` T (s),
               optional ``vertical`` (m/s peak, down positive)
push           instantaneous position offset ``ned``/``enu`` (m) of the airframe
shove          an external acceleration ``ned``/``enu`` (m/s², world frame) on the airframe for
               ``duration`` s (ArduPilot SITL's SIM_SHOVE_X/Y/Z for SIM_SHOVE_TIME, which the
               ArduPilot flavour also takes as parameters, in the body frame)
packet_loss    ``percent`` 0..100, ``direction`` up (ground->vehicle) | down | both,
               ``duration`` (s, default forever)
latency        ``ms`` added one-way delay in both directions (simulated time), ``duration``
link_cut       nothing in either direction for ``duration`` (s or ``forever``)
crash          the vehicle stops responding (silent, motors off, falls)
battery        remaining charge set to ``percent`` (to exercise the low-battery failsafe)
estimator_fail the position estimate goes bad for ``duration`` (default forever): ESTIMATOR_STATUS
               / EKF_STATUS_REPORT lose their position flags, arming and position modes are
               refused, ArduPilot's EKF failsafe lands a flying vehicle
home_shift     the autopilot moves its home altitude by ``up`` (m) in flight, as PX4's
               commander does for 120 s after takeoff when its GNSS altitude and baro disagree
               (HomePosition::update, steps over 1 m): HOME_POSITION is sent again at once,
               heights above home and the GF_MAX_VER_DIST / FENCE_ALT_MAX ceiling move with it
=============  ==============================================================================
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

KINDS = ("wind", "gust", "push", "shove", "packet_loss", "latency", "link_cut", "crash", "battery",
         "estimator_fail", "home_shift")
FOREVER = math.inf
MAX_FILE_BYTES = 1 << 20


class FaultError(ValueError):
    """Bad faults input; the message names the file and field."""


@dataclass(frozen=True)
class FaultEvent:
    at: float
    kind: str
    clock: str = "arming"  # "arming" | "boot"
    vector_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    magnitude: float = 0.0
    bearing_deg: float = 0.0
    vertical: float = 0.0
    duration: float = FOREVER
    percent: float = 0.0
    direction: str = "both"
    latency_ms: float = 0.0
    turbulence: float = 0.0


@dataclass
class FaultSchedule:
    """Events sorted by time on each clock; ``pop_due`` hands out the ones now due."""

    events: list[FaultEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._boot = sorted((e for e in self.events if e.clock == "boot"), key=lambda e: e.at)
        self._arm = sorted((e for e in self.events if e.clock == "arming"), key=lambda e: e.at)

    def pop_due(self, boot_t: float, arm_t: float | None) -> list[FaultEvent]:
        due: list[FaultEvent] = []
        while self._boot and self._boot[0].at <= boot_t:
            due.append(self._boot.pop(0))
        if arm_t is not None:
            while self._arm and self._arm[0].at <= arm_t:
                due.append(self._arm.pop(0))
        return due

    def extend(self, more: list[FaultEvent]) -> FaultSchedule:
        return FaultSchedule(self.events + more)

    @classmethod
    def load(cls, path: str | Path) -> FaultSchedule:
        import stat

        import yaml

        name = str(path)
        try:
            st = Path(path).stat()
            if not stat.S_ISREG(st.st_mode):
                raise FaultError(f"{name}: cannot read: not a regular file")
            if st.st_size > MAX_FILE_BYTES:
                raise FaultError(f"{name}: {st.st_size} bytes, more than the "
                                 f"{MAX_FILE_BYTES} a faults file may have")
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise FaultError(f"{name}: cannot read: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise FaultError(f"{name}: cannot read: not UTF-8 text") from None
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise FaultError(f"{name}: not YAML: {str(exc).splitlines()[0]}") from None
        except RecursionError:
            raise FaultError(f"{name}: not YAML: nested too deeply") from None
        return cls.from_document(doc, name)

    @classmethod
    def from_document(cls, doc: Any, name: str = "faults") -> FaultSchedule:
        """The schedule of a parsed YAML document (the schema: :mod:`sitl_mock.fault_schema`,
        loaded only now); :class:`FaultError` names ``name`` and the first bad field."""
        from sitl_mock.fault_schema import parse_document

        return cls(list(parse_document(doc, name)))


def events_from_cli(args: Any) -> list[FaultEvent]:
    """Quick faults from flags (see ``sitl_mock.__main__``); bad values raise FaultError."""
    out: list[FaultEvent] = []

    def nums(flag: str, text: str, n_min: int, n_max: int) -> list[str]:
        parts = [p.strip() for p in text.split(",")]
        if not n_min <= len(parts) <= n_max:
            raise FaultError(f"--{flag}: expected {n_min}..{n_max} comma-separated values")
        return parts

    def f(flag: str, s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise FaultError(f"--{flag}: {s!r} is not a number") from None
        if math.isnan(v):
            raise FaultError(f"--{flag}: {s!r} is not a number")
        return v

    if getattr(args, "wind", None):
        p = nums("wind", args.wind, 3, 3)
        out.append(FaultEvent(0.0, "wind", "boot", vector_ned=tuple(f("wind", x) for x in p)))
    for g in getattr(args, "gust", None) or []:
        p = nums("gust", g, 4, 4)
        out.append(FaultEvent(f("gust", p[0]), "gust", bearing_deg=f("gust", p[1]),
                              magnitude=f("gust", p[2]), duration=max(f("gust", p[3]), 1e-3)))
    for g in getattr(args, "push", None) or []:
        p = nums("push", g, 4, 4)
        out.append(FaultEvent(f("push", p[0]), "push",
                              vector_ned=tuple(f("push", x) for x in p[1:])))
    if getattr(args, "packet_loss", None):
        p = nums("packet-loss", args.packet_loss, 1, 4)
        pct = f("packet-loss", p[0])
        if not 0.0 <= pct <= 100.0:
            raise FaultError("--packet-loss: percent must be in [0, 100]")
        direction = p[1] if len(p) > 1 else "both"
        if direction not in ("up", "down", "both"):
            raise FaultError("--packet-loss: direction must be up, down or both")
        at = f("packet-loss", p[2]) if len(p) > 2 else 0.0
        dur = f("packet-loss", p[3]) if len(p) > 3 else FOREVER
        out.append(FaultEvent(at, "packet_loss", "boot" if len(p) <= 2 else "arming",
                              percent=pct, direction=direction, duration=dur))
    if getattr(args, "latency", None):
        p = nums("latency", args.latency, 1, 3)
        at = f("latency", p[1]) if len(p) > 1 else 0.0
        dur = f("latency", p[2]) if len(p) > 2 else FOREVER
        out.append(FaultEvent(at, "latency", "boot" if len(p) == 1 else "arming",
                              latency_ms=f("latency", p[0]), duration=dur))
    for g in getattr(args, "link_cut", None) or []:
        p = nums("link-cut", g, 2, 2)
        dur = FOREVER if p[1] in ("forever", "inf") else f("link-cut", p[1])
        out.append(FaultEvent(f("link-cut", p[0]), "link_cut", duration=dur))
    if getattr(args, "crash_at", None) is not None:
        out.append(FaultEvent(float(args.crash_at), "crash"))
    if getattr(args, "estimator_fail", None):
        p = nums("estimator-fail", args.estimator_fail, 1, 2)
        at = f("estimator-fail", p[0])
        dur = f("estimator-fail", p[1]) if len(p) > 1 else FOREVER
        if at < 0 or dur < 0:
            raise FaultError("--estimator-fail: times must be >= 0")
        out.append(FaultEvent(at, "estimator_fail", "boot", duration=dur))
    return out


class WindModel:
    """Steady wind + Gauss-Markov turbulence + superposed 1-cosine gusts (NED, m/s)."""

    TURB_TAU = 2.0  # s

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(f"wind-{seed}")
        self.steady = (0.0, 0.0, 0.0)
        self.steady_until = FOREVER
        self.turbulence = 0.0
        self.turb = [0.0, 0.0, 0.0]
        self.gusts: list[tuple[float, float, float, float, float]] = []  # t0, T, n, e, d peaks
        self.value = (0.0, 0.0, 0.0)

    def set_steady(self, ev: FaultEvent, now: float) -> None:
        self.steady = ev.vector_ned
        self.turbulence = ev.turbulence
        self.steady_until = now + ev.duration

    def add_gust(self, ev: FaultEvent, now: float) -> None:
        b = math.radians(ev.bearing_deg)
        self.gusts.append((now, ev.duration, ev.magnitude * math.cos(b),
                           ev.magnitude * math.sin(b), ev.vertical))

    def update(self, now: float, dt: float) -> tuple[float, float, float]:
        """Advance the turbulence state by dt and return the wind at ``now``."""
        if now >= self.steady_until:
            self.steady, self.turbulence, self.steady_until = (0.0, 0.0, 0.0), 0.0, FOREVER
        n, e, d = self.steady
        if self.turbulence > 0.0:
            # x <- a x + sigma sqrt(1 - a^2) N(0, 1), a = exp(-dt / tau)
            a = math.exp(-dt / self.TURB_TAU)
            k = self.turbulence * math.sqrt(1.0 - a * a)
            t = self.turb
            for i in range(3):
                t[i] = a * t[i] + k * self.rng.gauss(0.0, 1.0)
            n, e, d = n + t[0], e + t[1], d + 0.3 * t[2]
        if self.gusts:
            keep = []
            for g in self.gusts:
                t0, T, gn, ge, gd = g
                tau = now - t0
                if tau <= T:
                    s = 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / T))
                    n, e, d = n + s * gn, e + s * ge, d + s * gd
                    keep.append(g)
            self.gusts = keep
        self.value = (n, e, d)
        return self.value

    @property
    def active(self) -> bool:
        return bool(self.gusts) or self.turbulence > 0.0 or self.steady != (0.0, 0.0, 0.0)


@dataclass
class LinkConditions:
    """Current link impairments (simulated-time expiries); read by the UDP link."""

    loss_up: float = 0.0  # probability 0..1
    loss_down: float = 0.0
    latency_s: float = 0.0
    cut: bool = False
    crashed: bool = False
    _effects: list[tuple[float, FaultEvent]] = field(default_factory=list)

    def apply(self, ev: FaultEvent, now: float) -> None:
        self._effects.append((now + ev.duration, ev))
        self._recompute(now)

    def expire(self, now: float) -> None:
        if self._effects and any(end <= now for end, _ in self._effects):
            self._effects = [(end, ev) for end, ev in self._effects if end > now]
            self._recompute(now)

    def _recompute(self, now: float) -> None:
        self.loss_up = self.loss_down = self.latency_s = 0.0
        self.cut = False
        for _end, ev in self._effects:
            if ev.kind == "packet_loss":
                p = ev.percent / 100.0
                if ev.direction in ("up", "both"):
                    self.loss_up = max(self.loss_up, p)
                if ev.direction in ("down", "both"):
                    self.loss_down = max(self.loss_down, p)
            elif ev.kind == "latency":
                self.latency_s = max(self.latency_s, ev.latency_ms / 1000.0)
            elif ev.kind == "link_cut":
                self.cut = True
