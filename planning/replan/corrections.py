"""Closed-form corrections and sample helpers: the minimum-jerk rejoin (exact for the
dynamics of eq. 5), rejoin reachability, route tracking, padding and splicing."""

from __future__ import annotations

import functools
import logging
from collections.abc import Mapping
from typing import Any

import numpy as np

# imported here, not on the first correction: its import costs ~1 s (measured), a replan's
# whole budget
from scipy.linalg import solve_banded

from planning.mission import Limits
from planning.optimizer import (
    StateGuess,
)
from planning.replan.requests import (
    DroneState,
)
from planning.trajectory import VehicleTrajectory

log = logging.getLogger(__name__)


# ---- helpers ------------------------------------------------------------------------------------


def rejoin_reachable(state: DroneState, p1: np.ndarray, v1: np.ndarray, n: int, ts: float,
                     limits: Limits, tol: float = 1e-9) -> bool:
    """Whether the dynamics of eq. 5 can take ``state`` (a₀ pinned: acceleration continuity)
    to (p1, v1) in ``n`` steps within ``limits`` — exact, per axis (box limits decouple).

    v_1 = v₀ + Ts a₀ is fixed; forward, v_k ∈ F_k = [v_1 + (k−1)Ts ǎ, v_1 + (k−1)Ts â] and
    backward from v_n = v1, v_k ∈ B_k = [v1 − (n−k)Ts â, v1 − (n−k)Ts ǎ], both within [v̌, v̂].
    A feasible velocity profile exists iff L_k = max(F_k.lo, B_k.lo, v̌) <= U_k = min(F_k.hi,
    B_k.hi, v̂) for every k; U (and L) is itself feasible (its steps lie in [Ts ǎ, Ts â]) and
    is the pointwise largest (smallest) feasible profile. Since p_n = p₀ + Ts Σ (v_k + v_{k+1})/2
    grows with every v_k and the feasible set is convex, p1 is reachable iff it lies between
    the positions of L and U."""
    if n < 1:
        return False
    p0, v0, a0 = state.p, state.v, state.a
    vlo, vhi = np.asarray(limits.velocity.lo, float), np.asarray(limits.velocity.hi, float)
    alo = np.asarray(limits.acceleration.lo, float)
    ahi = np.asarray(limits.acceleration.hi, float)
    p1, v1 = np.asarray(p1, float), np.asarray(v1, float)
    if np.any(v1 < vlo - tol) or np.any(v1 > vhi + tol):
        return False
    k = np.arange(n + 1, dtype=float)[:, None]
    v_first = v0 + ts * np.asarray(a0, float)
    back = (n - k) * ts
    upper = np.minimum(np.minimum(vhi, v_first + (k - 1) * ts * ahi), v1 - back * alo)
    lower = np.maximum(np.maximum(vlo, v_first + (k - 1) * ts * alo), v1 - back * ahi)
    upper[0], lower[0] = v0, v0
    if n >= 1:
        upper[1] = np.minimum(upper[1], v_first)
        lower[1] = np.maximum(lower[1], v_first)
    if np.any(lower > upper + 1e-7):
        return False
    reach_hi = p0 + ts * 0.5 * (upper[:-1] + upper[1:]).sum(axis=0)
    reach_lo = p0 + ts * 0.5 * (lower[:-1] + lower[1:]).sum(axis=0)
    return bool(np.all(p1 <= reach_hi + 1e-6) and np.all(p1 >= reach_lo - 1e-6))


def _track(state: DroneState, guess: StateGuess, ts: float, omega: float = 2.0
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of eq. 5 from ``state`` (a₀ kept) that follow ``guess``: a_k = a*_k +
    ω²(p*_k − p_k) + 2ω(v*_k − v_k) (critically damped), so that the primitives'
    sub-sample switches do not drift the rollout away from the route."""
    n = len(guess.a) - 1
    p = np.zeros((n + 1, 3))
    v = np.zeros((n + 1, 3))
    a = np.zeros((n + 1, 3))
    p[0], v[0], a[0] = state.p, state.v, state.a
    gp, gv, ga = (np.asarray(x, float) for x in (guess.p, guess.v, guess.a))
    for k in range(n):
        if k > 0:
            a[k] = ga[k] + omega * omega * (gp[k] - p[k]) + 2 * omega * (gv[k] - v[k])
        p[k + 1] = p[k] + ts * v[k] + 0.5 * ts * ts * a[k]
        v[k + 1] = v[k] + ts * a[k]
    a[n] = ga[n] + omega * omega * (gp[n] - p[n]) + 2 * omega * (gv[n] - v[n])
    return p, v, a


def _scaled(limits: Limits, factor: float) -> Limits:
    """``limits`` with every bound times ``factor`` (0 < factor <= 1)."""
    def axis(ax: Any) -> dict[str, list[float]]:
        return {"min": [factor * x for x in ax.min], "max": [factor * x for x in ax.max]}
    return Limits.model_validate({"velocity": axis(limits.velocity),
                                  "acceleration": axis(limits.acceleration)})



def correction(ts: float, n: int, dp0: np.ndarray, dv0: np.ndarray,
               da0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The minimum-jerk discrete correction δ of an offset, per axis (eq. 5 dynamics; see
    :func:`_correction_solve`). The correction is linear in (δp₀, δv₀, δa₀) and the same on
    every axis, so it is G_n (δp₀; δv₀; δa₀) with the (n + 1) x 3 responses G_n to each unit
    offset, solved once per (Ts, n) and kept (a replan tries up to a dozen rejoin times; the
    KKT solve was most of the minimum-jerk fallback's cost). Returns (δp, δv, δa), each
    (n + 1, 3)."""
    x = np.vstack([np.asarray(z, float).reshape(1, 3) for z in (dp0, dv0, da0)])
    g_p, g_v, g_a = _correction_map(float(ts), int(n))
    return g_p @ x, g_v @ x, g_a @ x


@functools.lru_cache(maxsize=4096)
def _correction_map(ts: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(G_p, G_v, G_a): column j the correction of a unit offset j (δp₀, δv₀, δa₀ = e_j).
    Axes are independent, so one solve with the offsets (1, 0, 0), (0, 1, 0), (0, 0, 1)
    gives all three columns at once."""
    eye = np.eye(3)
    out = _correction_solve(ts, n, eye[0], eye[1], eye[2])
    for g in out:
        g.setflags(write=False)
    return out


def _correction_solve(ts: float, n: int, dp0: np.ndarray, dv0: np.ndarray,
                      da0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The minimum-jerk discrete correction δ of an offset, per axis (eq. 5 dynamics).

    δp_{k+1} = δp_k + Ts δv_k + Ts²/2 u_k,  δv_{k+1} = δv_k + Ts u_k,  from (δp₀, δv₀), u₀ = δa₀,
    to δp_n = δv_n = 0, minimising Σ_{k=0}^{n-1} (u_{k+1} − u_k)² with u_n = 0 (the reference's
    acceleration from the rejoin on). With A^j B = (Ts²(j + ½), Ts) the end condition is
    Σ_k A^{n−1−k} B u_k = −A^n (δp₀, δv₀): a small equality-constrained least-squares problem
    in u_1..u_{n−1}, solved through its KKT system. Returns (δp, δv, δa), each (n + 1, 3).
    """
    dp0, dv0, da0 = (np.asarray(x, float).reshape(3) for x in (dp0, dv0, da0))
    m = n - 1  # free u_1..u_{n-1}
    dp = np.zeros((n + 1, 3))
    dv = np.zeros((n + 1, 3))
    du = np.zeros((n + 1, 3))
    if n < 2:
        u = np.vstack([da0[None], np.zeros((max(n - 1, 0), 3))])[:max(n, 1)]
    elif m == 1:  # n = 2: the best the one free acceleration can do (least squares)
        c = np.array([ts * ts * 0.5, ts])  # A^0 B for u_1
        rhs_end = -np.column_stack([dp0 + n * ts * dv0, dv0]).T \
            - np.array([ts * ts * 1.5, ts])[:, None] * da0[None, :]
        u1 = (c @ rhs_end) / (c @ c)
        u = np.vstack([da0[None, :], u1[None, :]])
    else:
        # objective Σ_k (u_{k+1} − u_k)² over the free x = u_1..u_m = ‖D x + e‖², e_0 = −u_0:
        # DᵀD = tridiag(−1, 2, −1) =: H (SPD); constraints C x = r (the end conditions).
        # KKT: x = −H⁻¹(Dᵀe + Cᵀμ), μ = −(C H⁻¹ Cᵀ)⁻¹ (r + C H⁻¹ Dᵀe): banded solves, O(n)
        j = n - 1 - np.arange(n)  # A^{n-1-k} B for k = 0..n-1
        c_all = np.vstack([ts * ts * (j + 0.5), np.full(n, ts)])  # (2, n)
        c = c_all[:, 1:]  # (2, m)
        r = -np.column_stack([dp0 + n * ts * dv0, dv0]).T - c_all[:, :1] * da0[None, :]
        band = np.zeros((3, m))
        band[0, 1:] = -1.0
        band[1, :] = 2.0
        band[2, :-1] = -1.0
        dte = np.zeros((m, 3))
        dte[0] = -da0  # Dᵀe: only the first difference u_1 − u_0 holds u_0 (e_0 = −u_0)
        sol = solve_banded((1, 1), band, np.hstack([dte, c.T]), check_finite=False)
        h_dte, h_ct = sol[:, :3], sol[:, 3:]
        s_mat = c @ h_ct  # (2, 2)
        mu = -np.linalg.solve(s_mat, r + c @ h_dte)  # (2, 3)
        x = -(h_dte + h_ct @ mu)
        u = np.vstack([da0[None, :], x])
    # the rollout, as running sums (δv_{k+1} = δv_k + Ts u_k, δp_{k+1} = δp_k + Ts δv_k +
    # Ts²/2 u_k): a Python loop over the samples cost ~10 ms of a correction's ~15
    u = np.asarray(u, float)[:n]
    dv = np.add.accumulate(np.vstack([dv0[None], ts * u]), axis=0)
    dp = np.add.accumulate(np.vstack([dp0[None], ts * dv[:-1] + 0.5 * ts * ts * u]), axis=0)
    du[:n] = u
    return dp, dv, du


def _pad_prefix(state: DroneState, guess: StateGuess, pad: int, ts: float
                ) -> tuple[tuple[np.ndarray, np.ndarray], list[tuple[int, Any, Any, Any]],
                           StateGuess]:
    """Pins, initial state and guess for a window padded with ``pad`` virtual samples at rest
    at p₀ − Ts·v₀/2 (a_{P−1} = v₀/Ts takes the dynamics exactly to (p₀, v₀) at sample P);
    without padding a₀ is pinned (acceleration continuity at the splice)."""
    if not pad:
        return (state.p, state.v), [(0, None, None, state.a)], guess
    p_pad = state.p - 0.5 * ts * state.v
    rest = np.zeros(3)
    # only the accelerations are pinned: from (p_pad, 0) the dynamics give every virtual
    # sample and (p₀, v₀) at sample P exactly (pinning p and v as well would count each
    # virtual sample's equalities twice: CasADi then warns "NLP is overconstrained")
    pins: list[tuple[int, Any, Any, Any]] = [
        (k, None, None, state.v / ts if k == pad - 1 else rest) for k in range(pad)]
    pins.append((pad, None, None, state.a))
    g = StateGuess(np.vstack([np.repeat(p_pad[None], pad, 0), guess.p]),
                   np.vstack([np.zeros((pad, 3)), guess.v]),
                   np.vstack([np.zeros((pad - 1, 3)), (state.v / ts)[None], guess.a]))
    return (p_pad, np.zeros(3)), pins, g


def _worst(values: Mapping[str, float]) -> str:
    if not values:
        return "no specs"
    name = min(values, key=lambda k: values[k])
    return f"{name} ρ={values[name]:.3f}"


def _window_positions(arr: np.ndarray, k_s: int, n: int, pad: int) -> np.ndarray:
    """A fixed drone's positions for a window of n steps from k_s, preceded by ``pad`` copies
    of its k_s position (the padded samples), held at its last sample."""
    arr = np.asarray(arr, float).reshape(-1, 3)
    idx = np.minimum(np.arange(k_s, k_s + n + 1), len(arr) - 1)
    out = arr[idx]
    if pad:
        out = np.vstack([np.repeat(out[:1], pad, 0), out])
    return out


def _extend(ref: VehicleTrajectory, k_end: int) -> VehicleTrajectory:
    """The reference on 0..k_end (held at rest at its last sample if shorter)."""
    k_len = len(ref.t)
    if k_end + 1 <= k_len:
        return ref
    extra = k_end + 1 - k_len
    ts = ref.ts
    t = np.concatenate([ref.t, ref.t[-1] + ts * np.arange(1, extra + 1)])
    return VehicleTrajectory(ref.vehicle_id, t,
                             np.vstack([ref.p, np.repeat(ref.p[-1:], extra, 0)]),
                             np.vstack([ref.v, np.zeros((extra, 3))]),
                             np.vstack([ref.a, np.zeros((extra, 3))]),
                             np.concatenate([ref.yaw, np.repeat(ref.yaw[-1:], extra)]))


def _splice_samples(ref: VehicleTrajectory, k_s: int, p: np.ndarray, v: np.ndarray,
                    a: np.ndarray, hold_after: bool = False,
                    yaw: np.ndarray | None = None) -> VehicleTrajectory:
    """``ref`` with samples k_s.. replaced by (p, v, a) (and ``yaw``, else the reference's);
    after them the reference again, or (``hold_after``) the last new sample at rest."""
    n = len(p)
    k_len = max(len(ref.t), k_s + n)
    ref = _extend(ref, k_len - 1)
    out_p, out_v, out_a = ref.p.copy(), ref.v.copy(), ref.a.copy()
    out_yaw = ref.yaw.copy()
    out_p[k_s:k_s + n], out_v[k_s:k_s + n], out_a[k_s:k_s + n] = p, v, a
    if yaw is not None:
        out_yaw[k_s:k_s + n] = yaw
    if hold_after and k_s + n < k_len:
        out_p[k_s + n:] = p[-1]
        out_v[k_s + n:] = 0.0
        out_a[k_s + n:] = 0.0
        out_yaw[k_s + n:] = out_yaw[k_s + n - 1]
    return VehicleTrajectory(ref.vehicle_id, ref.t.copy(), out_p, out_v, out_a, out_yaw)
