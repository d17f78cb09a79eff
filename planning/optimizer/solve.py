"""Solving the NLP by a deadline: bounds, parameters, IPOPT's iteration callback."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

import numpy as np

from planning.mission import Limits
from planning.optimizer.guesses import (
    StateGuess,
    _rollout,
)
from planning.optimizer.options import (
    IterationCallback,
    NLPSolution,
    Pin,
)
from planning.specs import MissionSpec

log = logging.getLogger(__name__)


class _Solve:
    """Solves of a built :class:`TrajectoryOptimizer` (a part of it)."""

    def solve(
        self,
        guess: Mapping[str, StateGuess],
        initial: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None,
        limits: Mapping[str, Limits] | None = None,
        fixed_positions: Mapping[str, np.ndarray] | None = None,
        fixed_start_step: int = 0,
        final: Mapping[str, tuple[Sequence[float] | None, Sequence[float] | None]] | None = None,
        on_iteration: IterationCallback | None = None,
        stop_at_smooth: float | None = None,
        pins: Mapping[str, Sequence[Pin]] | None = None,
        active: Collection[str] | Mapping[str, bool] | None = None,
        stop_at_exact: float | None = None,
        deadline: float | None = None,
        first_start: int = 0,
        recover: Mapping[str, float] | None = None,
        grace_steps: int = 0,
        absent: Mapping[str, Sequence[float] | None] | None = None,
    ) -> NLPSolution:
        """Solve from ``guess`` (per drone p, v, a on the K samples).

        ``initial``: (p_0, v_0) per drone (default: the guess's first sample). ``limits``: per
        drone (default: nominal). ``fixed_positions``: the fixed drones' (K', 3) positions on
        the mission grid, used from ``fixed_start_step``. ``final``: optional (p_N, v_N) per drone
        (``None`` entries leave it free). ``pins``: per drone (k, p_k, v_k, a_k) samples fixed
        through their bounds (``None`` leaves that part free), e.g. a₀ for acceleration
        continuity at a splice or a pinned prefix. ``active``: the tasks on (see
        :meth:`active_units`). ``stop_at_smooth`` / ``stop_at_exact`` end IPOPT early once the
        iterate's ρ̃ / exact ρ (of the active spec) reaches that value. ``deadline``
        (``time.perf_counter()`` seconds): IPOPT is stopped at the first iteration after it and
        the best dynamically feasible iterate is returned (status ``Stopped_At_Deadline``).
        ``first_start``: task windows (◇ of tr / bla) may only start at samples >= it (a pinned
        prefix of virtual samples must not count as dwell or sweep time). ``recover``:
        {safety sub-spec name: lift} applied on samples < ``grace_steps`` (a state that already
        violates it: the lift is slack − its ρ at the start, see planning/replan.py).
        ``absent`` (a solver built with ``presence``): planned drones that are not there,
        {id: last position (an obstacle the others keep Γ_dis from) or None (gone)}; their
        accelerations are pinned at 0 from rest there (at their start if None), they need no
        guess, and the result has only the present drones.

        One function: the solver's parameters are assembled in the order the NLP declares them,
        so that the two read side by side."""
        absent = dict(absent or {})
        if absent and not getattr(self, "presence", False):
            raise ValueError("absent drones need a solver built with presence parameters")
        guess, initial, pins = dict(guess), dict(initial or {}), dict(pins or {})
        for vid, where in absent.items():
            if vid not in self.vehicle_ids:
                raise ValueError(f"absent drone {vid!r} is not planned by this solver")
            p_hold = np.asarray(self.mission.vehicle(vid).start if where is None else where,
                                float).reshape(3)
            k_len = self.steps + 1
            zero = np.zeros(3)
            guess[vid] = StateGuess(np.repeat(p_hold[None], k_len, 0), np.zeros((k_len, 3)),
                                    np.zeros((k_len, 3)))
            initial[vid] = (p_hold, zero)
            # a = 0 throughout, from rest at p_hold: the dynamics hold p there (pinning p and
            # v too would leave IPOPT equalities without free variables)
            pins[vid] = [(k, None, None, zero) for k in range(k_len)]
            final = {**(final or {}), vid: (None, None)}
        present = tuple(v for v in self.vehicle_ids if v not in absent)
        for vid in self.vehicle_ids:
            if vid not in initial:
                initial[vid] = (guess[vid].p[0], guess[vid].v[0])
        limits = {vid: (limits or {}).get(vid, self.mission.vehicle(vid).limits)
                  for vid in self.vehicle_ids}
        lbx, ubx = self._bounds(initial, limits, final, pins)
        x0 = np.clip(self.pack(guess), lbx, ubx)
        units = self.active_units(active)
        params = self._params(fixed_positions, fixed_start_step, units, first_start, recover,
                              grace_steps, absent)
        lbg = np.zeros(self.n_g)
        ubg = np.zeros(self.n_g)
        if self.options.margin_constraint:
            lbg[-1], ubg[-1] = self.mission.planner.margin, np.inf
        exact_target = stop_at_exact if stop_at_exact is not None else self.options.stop_at_exact
        exact_fn = None
        if exact_target is not None:
            # the exact ρ of the real samples (from first_start: a pinned prefix is virtual)
            k_len = self.steps + 1
            fixed_now = {}
            for vid in self.fixed_ids:
                arr = np.asarray(fixed_positions[vid], float).reshape(-1, 3)  # type: ignore[index]
                idx = np.minimum(np.arange(fixed_start_step, fixed_start_step + k_len),
                                 len(arr) - 1)
                fixed_now[vid] = arr[idx][first_start:]
            for vid, where in absent.items():
                if where is not None:
                    fixed_now[vid] = np.asarray(where, float).reshape(1, 3)
            tasks = tuple(u for u in self.task_units if u in units)
            spec = MissionSpec.build(
                self.mission, vehicles=present, tasks=tasks,
                horizon=(self.steps - first_start) * self.ts, fixed_positions=fixed_now,
                safety=self._safety, home=self._home)

            def exact_fn(xk: np.ndarray) -> float:
                st = self.unpack(xk)
                return spec.robustness({vid: st[vid].p[first_start:] for vid in present})

        with self._lock:
            self._callback.reset(on_iteration, stop_at_smooth if stop_at_smooth is not None
                                 else self.options.stop_at_smooth, exact_fn, exact_target,
                                 deadline)
            t0 = time.perf_counter()
            res = self.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=params)
            solve_time = time.perf_counter() - t0
            stats = self.solver.stats()
            stopped = self._callback.stopped
            reason = self._callback.reason
            best_x = self._callback.best_x
            history = list(self._callback.history)
        x = np.asarray(res["x"], float).reshape(-1)
        if reason == "deadline" and best_x is not None:
            x = best_x
        x = np.clip(x, lbx, ubx)
        states = self.unpack(x)
        p_out, v_out, a_out = {}, {}, {}
        for vid in present:
            st = states[vid]
            # re-integrate so p, v obey the discrete dynamics exactly from the initial state
            p, v = _rollout(st.p[0], st.v[0], st.a[:-1], self.ts)
            p_out[vid], v_out[vid], a_out[vid] = p, v, st.a
        status = str(stats.get("return_status", "unknown"))
        if stopped:
            status = "Stopped_At_Deadline" if reason == "deadline" else \
                "Stopped_At_Target_Robustness"
        self.last_solution_x = x
        packed = self.pack({**{vid: guess[vid] for vid in absent},
                            **{vid: StateGuess(p_out[vid], v_out[vid], a_out[vid])
                               for vid in present}})
        rho = float(self._rho_fn(packed, params))
        return NLPSolution(
            p=p_out, v=v_out, a=a_out,
            smooth_robustness=rho,
            iterations=int(stats.get("iter_count", len(history))),
            solve_time=solve_time,
            status=status,
            success=bool(stats.get("success", False)) or (stopped and reason == "target"),
            history=history,
            objective=-float(res["f"]),
        )


def _iteration_recorder_class() -> type:
    """The IPOPT iteration callback class (a ``casadi.Callback`` subclass, defined on first use
    so that importing this module does not import CasADi; long because CasADi asks for its
    whole signature, method by method)."""
    import casadi as ca

    class Recorder(ca.Callback):
        """IPOPT iteration callback: records (iteration, ρ̃), reports progress, stops early."""

        def __init__(self, nx: int, ng: int, np_: int) -> None:
            ca.Callback.__init__(self)
            self.nx, self.ng, self.np_ = nx, ng, np_
            self.history: list[tuple[int, float]] = []
            self.on_iteration: IterationCallback | None = None
            self.target: float | None = None
            self.exact_fn: Callable[[np.ndarray], float] | None = None
            self.exact_target: float | None = None
            self.deadline: float | None = None
            self.stopped = False
            self.reason: str | None = None  # "target" | "deadline"
            self.best_x: np.ndarray | None = None  # best dynamically feasible iterate
            self.best_value = -np.inf
            self.last_time: float | None = None
            self.construct("iteration_recorder", {})

        def reset(
            self,
            on_iteration: IterationCallback | None,
            target: float | None,
            exact_fn: Callable[[np.ndarray], float] | None = None,
            exact_target: float | None = None,
            deadline: float | None = None,
        ) -> None:
            self.history = []
            self.on_iteration = on_iteration
            self.target = target
            self.exact_fn = exact_fn
            self.exact_target = exact_target
            self.deadline = deadline
            self.stopped = False
            self.reason = None
            self.best_x = None
            self.best_value = -np.inf
            self.last_time = time.perf_counter()

        def get_n_in(self) -> int:
            return ca.nlpsol_n_out()

        def get_n_out(self) -> int:
            return 1

        def get_name_in(self, i: int) -> str:
            return ca.nlpsol_out(i)

        def get_name_out(self, i: int) -> str:
            return "ret"

        def get_sparsity_in(self, i: int) -> Any:
            name = ca.nlpsol_out(i)
            if name == "f":
                return ca.Sparsity.scalar()
            if name in ("x", "lam_x"):
                return ca.Sparsity.dense(self.nx)
            if name in ("g", "lam_g"):
                return ca.Sparsity.dense(self.ng)
            if name == "lam_p":
                return ca.Sparsity.dense(self.np_)
            return ca.Sparsity(0, 0)

        def eval(self, arg: list) -> list:
            rho = -float(arg[ca.nlpsol_out().index("f")])
            g = np.asarray(arg[ca.nlpsol_out().index("g")]).reshape(-1)
            infeas = float(np.max(np.abs(g[: self.ng]))) if g.size else 0.0
            it = len(self.history)
            self.history.append((it, rho))
            if self.on_iteration is not None:
                self.on_iteration(it, rho, infeas)
            if infeas < 1e-6:
                if rho > self.best_value:
                    self.best_value = rho
                    self.best_x = np.asarray(arg[ca.nlpsol_out().index("x")]).reshape(-1).copy()
                if self.target is not None and rho >= self.target:
                    self.stopped, self.reason = True, "target"
                elif self.exact_fn is not None and self.exact_target is not None:
                    x = np.asarray(arg[ca.nlpsol_out().index("x")]).reshape(-1)
                    if self.exact_fn(x) >= self.exact_target:
                        self.stopped, self.reason = True, "target"
            now = time.perf_counter()
            # stop before an iteration that would end past the deadline (the last one's length
            # is the estimate), not only after one that did
            step = now - self.last_time if self.last_time is not None else 0.0
            self.last_time = now
            if not self.stopped and self.deadline is not None and now + step >= self.deadline:
                self.stopped, self.reason = True, "deadline"
            return [1 if self.stopped else 0]

    return Recorder


_RECORDER_CLASS: type | None = None


def _IterationRecorder(nx: int, ng: int, np_: int) -> Any:  # noqa: N802 - a class factory
    global _RECORDER_CLASS
    if _RECORDER_CLASS is None:
        _RECORDER_CLASS = _iteration_recorder_class()
    return _RECORDER_CLASS(nx, ng, np_)


