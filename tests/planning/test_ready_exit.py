"""A process that exits while a deadline-bounded solve is still in IPOPT on its thread (the
replanner without a worker process): the thread is joined at exit, so the process exits 0,
never 134 (``FATAL: exception not rethrown``: a solver thread unwound by the interpreter's
finalization in the middle of IPOPT's Python iteration callback)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_exit_with_a_solve_under_way_is_clean(tmp_path):
    script = tmp_path / "exit_mid_solve.py"
    script.write_text(textwrap.dedent("""
        import time
        from planning.mission import builtin_scenario, load_mission
        from planning.optimizer import OptimizerOptions, TrajectoryOptimizer, hover_guess
        from planning.replan.solvers import _call_by

        m = load_mission(builtin_scenario("wind_turbine"))
        opt = TrajectoryOptimizer(m, options=OptimizerOptions(max_iter=3000, tol=1e-12,
                                                              acceptable_iter=0))
        guess = {v: hover_guess(m.vehicle(v).start, opt.steps) for v in opt.vehicle_ids}

        def solve():
            return opt.solve(guess, deadline=time.perf_counter() + 4.0)

        # not back by then: the solve goes on on its thread while the process exits
        assert _call_by(time.perf_counter() + 0.3, solve) is None
        print("exiting", flush=True)
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         cwd=ROOT, timeout=600,
                         env={"PYTHONPATH": str(ROOT), "STLFLEET_SOLVER_CACHE": "off",
                              "PATH": "/usr/bin:/bin"})
    assert "exiting" in out.stdout, out.stderr[-2000:]
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    assert "FATAL" not in out.stderr
