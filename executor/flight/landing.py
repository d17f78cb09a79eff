"""Where and how to bring vehicles down apart: pure geometry, no I/O.

Every hold and landing the executor commands keeps the mission's separation Γ_dis (paper
eq. 3's ``dis`` term, ‖p_i − p_j‖ ≥ Γ_dis) between vehicles, from their real positions:

* **Hold.** An autopilot's own hold does not stop where it is commanded: ArduCopter's BRAKE
  carries on about 1 m from 0.9 m/s, PX4's AUTO.LOITER brakes at ``MPC_ACC_HOR`` after a short
  lag. :class:`DriftModel` predicts the stopping path, s(t) = v·t for t < t_r, then
  s(t) = v·t_r + v·τ − ½·a·τ² (τ = t − t_r) until rest, along the velocity. :func:`choose_holds`
  keeps the autopilot's hold for a vehicle whose predicted path keeps Γ_dis (or at least the
  distance it has now) from every other's, and brakes the others under offboard control,
  which stops along a commanded deceleration (:data:`OFFBOARD_BRAKE`).
* **Landing sites.** :func:`plan_landing` gives every vehicle a landing point: straight down
  when that column is clear, else its own home box, else the nearest clear point (rings around
  it, inside the workspace, outside every obstacle's footprint). A point is clear when it is at
  least Γ_dis + margin horizontally from every other landing point and every other vehicle's
  position (vertical columns that far apart never come closer than that, whatever the heights
  while descending; straight down, a vehicle above does not count: descending goes away from
  it, and that one's own site must then keep clear of this one's); the straight move there,
  at the vehicle's own height, keeps Γ_dis + margin in 3-D from every other vehicle's column
  (from where it is then down to the ground: the ones landing straight down descend while the
  moves are flown one after the other, in ``order``), or, from a pair already
  closer than that, only opens the gap. A vehicle with no clear point is refused: it holds,
  and the plan says why.
* **Descent.** :func:`column_blocker` tells whether another vehicle is within Γ_dis
  horizontally of a vehicle's column (it would descend onto or beside it): then it does not
  descend.
* :class:`SeparationMeter` keeps the minimum 3-D distance of every pair over a landing.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

Box = tuple[np.ndarray, np.ndarray]  # (lo, hi) ENU corners


@dataclass(frozen=True)
class DriftModel:
    """Stopping after a hold is commanded at speed v: ``reaction`` s at v, then ``decel``
    m/s² to rest; distance d(v) = v·t_r + v²/(2a)."""

    reaction: float
    decel: float

    def distance(self, speed: float) -> float:
        speed = abs(float(speed))
        return speed * self.reaction + speed * speed / (2.0 * self.decel)

    def duration(self, speed: float) -> float:
        return self.reaction + abs(float(speed)) / self.decel

    def path(self, p: np.ndarray, v: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Positions (len(times), 3) from ``p`` at velocity ``v`` braking by this model."""
        p = np.asarray(p, float)
        v = np.asarray(v, float)
        speed = float(np.linalg.norm(v))
        if speed < 1e-6:
            return np.repeat(p[None, :], len(times), axis=0)
        u = v / speed
        t = np.asarray(times, float)
        tau = np.clip(t - self.reaction, 0.0, speed / self.decel)
        s = speed * np.minimum(t, self.reaction) + speed * tau - 0.5 * self.decel * tau * tau
        return p[None, :] + np.outer(s, u)


#: the autopilots' own holds (ArduCopter BRAKE: ~1 m from 0.9 m/s as flown in SITL; PX4
#: AUTO.LOITER: a short lag, then MPC_ACC_HOR-limited braking)
HOLD_DRIFT: dict[str, DriftModel] = {
    "ardupilot": DriftModel(reaction=1.0, decel=2.5),
    "px4": DriftModel(reaction=0.3, decel=3.0),
}
#: the executor's own braking setpoints under offboard control (one tick, then 2 m/s²)
OFFBOARD_BRAKE = DriftModel(reaction=0.1, decel=2.0)


def hold_drift(autopilot: str) -> DriftModel:
    return HOLD_DRIFT.get(autopilot, HOLD_DRIFT["ardupilot"])


#: how far a hovering or landing vehicle wanders from its setpoint (m): PX4 0.3–0.4 m (its
#: estimate wanders in hover and its controller follows it), ArduCopter ~0.15 m
HOVER_WANDER: dict[str, float] = {"px4": 0.4, "ardupilot": 0.15}


def hover_wander(autopilot: str) -> float:
    return HOVER_WANDER.get(autopilot, max(HOVER_WANDER.values()))


def wander_margin(autopilots: Sequence[str], base: float = 0.1, pairs: int = 2) -> float:
    """Margin over Γ_dis: ``base`` plus what ``pairs`` (two: side by side) of the wanderiest
    vehicles can wander towards each other."""
    return base + pairs * max([hover_wander(a) for a in autopilots] or [0.0])


def min_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Least distance between two paths sampled at the same times (N, 3)."""
    return float(np.min(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1)))


def choose_holds(positions: Mapping[str, np.ndarray], velocities: Mapping[str, np.ndarray],
                 models: Mapping[str, DriftModel], separation: float, *,
                 fixed: Sequence[np.ndarray] = (), margin: float = 0.2,
                 dt: float = 0.05) -> dict[str, bool]:
    """True: ``vid`` may use its autopilot's hold; False: brake it under offboard control.

    A pair is fine when the least distance of the predicted stopping paths is at least
    min(Γ_dis + margin, the distance now) − 1 cm (a hold never brings two vehicles closer than
    the separation, nor closer than they are when the pair is already inside it). Greedy: the
    vehicle of a bad pair with the longer drift brakes under offboard control, until no pair
    is bad or nobody is left to switch."""
    vids = sorted(positions)
    mode_ok = {v: True for v in vids}
    horizon = max([models[v].duration(float(np.linalg.norm(velocities[v]))) for v in vids]
                  + [OFFBOARD_BRAKE.duration(3.0), dt])
    times = np.arange(0.0, horizon + dt, dt)

    def path(v: str) -> np.ndarray:
        model = models[v] if mode_ok[v] else OFFBOARD_BRAKE
        return model.path(positions[v], velocities[v], times)

    want = separation + margin
    for _ in range(len(vids) + 1):
        paths = {v: path(v) for v in vids}
        bad: tuple[str, str] | None = None
        for i, a in enumerate(vids):
            for b in vids[i + 1:]:
                now = float(np.linalg.norm(np.asarray(positions[a]) - positions[b]))
                if min_distance(paths[a], paths[b]) < min(want, now) - 0.01:
                    bad = (a, b)
                    break
            if bad is None:
                for q in fixed:
                    now = float(np.linalg.norm(np.asarray(positions[a]) - q))
                    if float(np.min(np.linalg.norm(paths[a] - q, axis=1))) < \
                            min(want, now) - 0.01:
                        bad = (a, a)
                        break
            if bad is not None:
                break
        if bad is None:
            return mode_ok
        cands = [v for v in set(bad) if mode_ok[v]]
        if not cands:
            return mode_ok  # both already brake as hard as the executor can
        worst = max(cands, key=lambda v: models[v].distance(
            float(np.linalg.norm(velocities[v]))))
        mode_ok[worst] = False
    return mode_ok


@dataclass(frozen=True)
class LandingSite:
    """Where ``vehicle`` lands: ``point`` (x, y on its ground), reached by flying to ``via``
    (above the point, at its height) first when ``move``."""

    vehicle: str
    point: np.ndarray
    via: np.ndarray
    move: bool
    how: str  # "straight down" | "home box" | "nearest clear point"


@dataclass
class LandingPlan:
    """Sites per vehicle; ``order``: the order the moves are flown (one at a time);
    ``refused``: the vehicles with no clear site, and why."""

    sites: dict[str, LandingSite] = field(default_factory=dict)
    order: list[str] = field(default_factory=list)
    refused: dict[str, str] = field(default_factory=dict)

    @property
    def moves(self) -> list[str]:
        return [v for v in self.order if v in self.sites and self.sites[v].move]

    def describe(self, vid: str) -> str:
        if vid in self.refused:
            return f"{vid}: no clear landing site ({self.refused[vid]}): holding"
        s = self.sites[vid]
        if not s.move:
            return f"{vid}: straight down at ({s.point[0]:.2f}, {s.point[1]:.2f})"
        return (f"{vid}: to ({s.point[0]:.2f}, {s.point[1]:.2f}) ({s.how}), then down")


def _h(a: np.ndarray, b: np.ndarray) -> float:
    return float(math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1])))


def point_segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """3-D distance from point q to segment ab."""
    q, a, b = (np.asarray(x, float) for x in (q, a, b))
    d = b - a
    n = float(d @ d)
    s = 0.0 if n < 1e-12 else float(np.clip((q - a) @ d / n, 0.0, 1.0))
    return float(np.linalg.norm(q - (a + s * d)))


def segment_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                     step: float = 0.05) -> float:
    """Least 3-D distance between segments a0a1 and b0b1 (a sampled every ``step`` m, each
    sample's exact distance to b: within ``step``/2 of the true least distance, never above
    it by more)."""
    a0, a1 = np.asarray(a0, float), np.asarray(a1, float)
    n = max(2, int(math.ceil(float(np.linalg.norm(a1 - a0)) / step)) + 1)
    return min(point_segment_distance(q, b0, b1) for q in np.linspace(a0, a1, n))


def _in_box_xy(p: np.ndarray, box: Box, pad: float) -> bool:
    lo, hi = box
    return bool(lo[0] - pad <= p[0] <= hi[0] + pad and lo[1] - pad <= p[1] <= hi[1] + pad)


def _box_distance(pts: np.ndarray, box: Box) -> np.ndarray:
    lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
    gap = np.maximum(np.maximum(lo - pts, pts - hi), 0.0)
    return np.linalg.norm(gap, axis=-1)


def _segment_hits_box(a: np.ndarray, b: np.ndarray, box: Box, pad: float,
                      step: float = 0.05) -> bool:
    """The way a→b comes within ``pad`` of the box (or, starting closer, closer still)."""
    n = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / step)) + 1)
    d = _box_distance(np.linspace(a, b, n), box)
    return bool(np.min(d) < min(pad, float(d[0])) - 1e-6)


def _ring_candidates(center: np.ndarray, max_radius: float, step: float = 0.25,
                     angles: int = 24) -> list[np.ndarray]:
    out = []
    r = step
    while r <= max_radius + 1e-9:
        for k in range(angles):
            th = 2.0 * math.pi * k / angles
            out.append(np.array([center[0] + r * math.cos(th), center[1] + r * math.sin(th)]))
        r += step
    return out


def plan_landing(positions: Mapping[str, np.ndarray], ground: Mapping[str, float],
                 separation: float, *, homes: Mapping[str, Box] | None = None,
                 workspace: Box | None = None, obstacles: Sequence[Box] = (),
                 fixed: Sequence[np.ndarray] = (), margin: float = 0.2,
                 obstacle_pad: float = 0.4, max_radius: float = 6.0,
                 order: Sequence[str] | None = None, edge: float = 0.3,
                 straight_margin: float | None = None) -> LandingPlan:
    """A landing site for every vehicle of ``positions`` (module docstring): straight down,
    else its home box's centre (``homes``), else the nearest clear point; ``fixed`` are
    positions of vehicles the executor does not land (on the ground, lost, a pilot's): they are
    kept clear of, as the others; a moved site keeps ``edge`` m inside the workspace (the
    fence); straight down is accepted with ``straight_margin`` (default ``margin``) over
    Γ_dis, a site it must fly to gets the full ``margin``. ``order`` (default: lowest first,
    then by id) is the order the moves are flown;
    both orders are tried and the plan with fewer refusals, then fewer moves, is kept."""
    orders = [list(order)] if order is not None else [
        sorted(positions, key=lambda v: (float(positions[v][2]) - ground.get(v, 0.0), v)),
        sorted(positions, key=lambda v: (-(float(positions[v][2]) - ground.get(v, 0.0)), v)),
    ]
    best: LandingPlan | None = None
    for o in orders:
        plan = _plan_in_order(positions, ground, separation, o, homes or {}, workspace,
                              obstacles, fixed, margin, obstacle_pad, max_radius, edge,
                              margin if straight_margin is None else straight_margin)
        key = (len(plan.refused), len(plan.moves))
        if best is None or key < (len(best.refused), len(best.moves)):
            best = plan
    assert best is not None
    return best


def _plan_in_order(positions: Mapping[str, np.ndarray], ground: Mapping[str, float],
                   separation: float, order: list[str], homes: Mapping[str, Box],
                   workspace: Box | None, obstacles: Sequence[Box],
                   fixed: Sequence[np.ndarray], margin: float, obstacle_pad: float,
                   max_radius: float, edge: float, straight_margin: float) -> LandingPlan:
    """:func:`plan_landing` for one order. One function: the checks (``site_ok``,
    ``path_ok``) read the plan as it is built and the vehicles' places as they change, and
    would take seven arguments each apart."""
    want = separation + margin
    plan = LandingPlan(order=list(order))
    where: dict[str, np.ndarray] = {v: np.asarray(p, float) for v, p in positions.items()}
    fixed = [np.asarray(q, float) for q in fixed]

    def site_ok(vid: str, xy: np.ndarray, straight: bool = False) -> str | None:
        want = separation + (straight_margin if straight else margin)
        if workspace is not None and not straight:  # (a vehicle outside comes down there)
            lo, hi = workspace
            if not (lo[0] + edge <= xy[0] <= hi[0] - edge
                    and lo[1] + edge <= xy[1] <= hi[1] - edge):
                return "outside the workspace"
        z = float(where[vid][2])
        for box in obstacles:  # (one wholly above it does not stand in its way down)
            if _in_box_xy(xy, box, obstacle_pad) and float(box[0][2]) < z:
                return "over an obstacle"
        for other, s in plan.sites.items():
            if _h(xy, s.point) < want:
                return f"{_h(xy, s.point):.2f} m from {other}'s landing site"
        for other, p in where.items():
            if other == vid or other in plan.sites:
                continue
            if straight and float(p[2]) > float(where[vid][2]):
                continue  # descending from below it only goes away from it
            if _h(xy, p) < want:
                return f"{_h(xy, p):.2f} m beside {other}"
        for q in fixed:
            if _h(xy, q) < want:
                return f"{_h(xy, q):.2f} m beside a vehicle on the ground or not ours"
        return None

    def too_close(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float | None:
        """The least distance from the way a→b to the column below q, when it is under
        Γ + margin and (for a pair already closer than that) under the distance now."""
        col_lo = np.array([q[0], q[1], min(float(q[2]), ground_of(q))])
        d = segment_distance(a, b, col_lo, q)
        now = point_segment_distance(a, col_lo, q)
        return d if d < min(want, now) - 1e-6 else None

    def ground_of(q: np.ndarray) -> float:
        return min([float(g) for g in ground.values()] + [float(q[2])])

    def path_ok(vid: str, a: np.ndarray, b: np.ndarray) -> str | None:
        # every other vehicle is its column from where it hovers down to the ground: the
        # ones landing straight down descend while the moves are flown
        for other, p in where.items():
            d = too_close(p, a, b) if other != vid else None
            if d is not None:
                return f"its way passes {d:.2f} m from {other}"
        for q in fixed:
            if too_close(q, a, b) is not None:
                return "its way passes a vehicle on the ground or not ours"
        for box in obstacles:
            if _segment_hits_box(a, b, box, obstacle_pad):
                return "its way crosses an obstacle"
        return None

    for vid in order:
        p = where[vid]
        g = float(ground.get(vid, 0.0))
        why = site_ok(vid, p[:2], straight=True)
        if why is None:
            plan.sites[vid] = LandingSite(vid, np.array([p[0], p[1], g]), p.copy(), False,
                                          "straight down")
            continue
        first_why = why
        cands: list[tuple[str, np.ndarray]] = []
        if vid in homes:
            lo, hi = homes[vid]
            cands.append(("home box", 0.5 * (np.asarray(lo, float)[:2]
                                             + np.asarray(hi, float)[:2])))
        rings = _ring_candidates(p[:2], max_radius)
        rings.sort(key=lambda xy: _h(xy, p))
        cands += [("nearest clear point", xy) for xy in rings]
        chosen = None
        for how, xy in cands:
            if site_ok(vid, xy) is not None:
                continue
            via = np.array([xy[0], xy[1], p[2]])
            if path_ok(vid, p, via) is not None:
                continue
            chosen = LandingSite(vid, np.array([xy[0], xy[1], g]), via, True, how)
            break
        if chosen is None:
            plan.refused[vid] = f"straight down: {first_why}; no clear point within " \
                                f"{max_radius:.0f} m"
            continue
        plan.sites[vid] = chosen
        where[vid] = chosen.via  # it waits there for the others' moves
    return plan


def column_blocker(vid: str, position: np.ndarray, others: Mapping[str, np.ndarray],
                   separation: float, above: float = 0.1) -> tuple[str, float] | None:
    """Another vehicle within Γ_dis horizontally of ``vid``'s column below it (up to
    ``above`` m higher: beside it): descending would bring them closer than Γ_dis; one
    higher up does not count (descending goes away from it). (id, horizontal distance)."""
    worst: tuple[str, float] | None = None
    for other, q in others.items():
        if other == vid or q is None or float(q[2]) > float(position[2]) + above:
            continue
        d = _h(position, q)
        if d < separation and (worst is None or d < worst[1]):
            worst = (other, d)
    return worst


class SeparationMeter:
    """Minimum 3-D distance of every pair, over the samples :meth:`add` is given
    (thread-safe): what a landing kept."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.pairs: dict[tuple[str, str], tuple[float, float]] = {}  # pair -> (min m, t)

    def add(self, t: float, positions: Mapping[str, np.ndarray | None]) -> None:
        items = sorted((v, np.asarray(p, float)) for v, p in positions.items() if p is not None)
        with self._lock:
            for i, (a, pa) in enumerate(items):
                for b, pb in items[i + 1:]:
                    d = float(np.linalg.norm(pa - pb))
                    old = self.pairs.get((a, b))
                    if old is None or d < old[0]:
                        self.pairs[(a, b)] = (d, t)

    def minimum(self) -> tuple[tuple[str, str], float, float] | None:
        with self._lock:
            if not self.pairs:
                return None
            pair, (d, t) = min(self.pairs.items(), key=lambda kv: kv[1][0])
            return pair, d, t

    def as_fields(self) -> list[dict[str, object]]:
        with self._lock:
            return [{"a": a, "b": b, "min_m": round(d, 3), "t": round(t, 3)}
                    for (a, b), (d, t) in sorted(self.pairs.items())]
