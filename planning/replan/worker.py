"""The replanner's heavy work in a worker process: solver builds, NLP solves, the MILP.

The flight loop (setpoint streamer, deviation check, minimum-jerk correction) runs in the
executor's interpreter; a solver build or an IPOPT iteration holds the interpreter that runs
it for hundreds of milliseconds, so those run here instead, in a process of their own
(forked by a ``forkserver``, a clean single-threaded process that imported the solver modules
once, or ``spawn`` where there is none: nothing of the flight's threads or sockets is
inherited), which holds its own
:class:`~planning.replan.Replanner` and solvers. The executor's replanner keeps everything
cheap (windows, the minimum-jerk correction, the exact checks, the hold) and asks the worker
for

* ``solve``: one NLP solve on a solver shape (:meth:`Replanner.solve_here` there), with the
  deadline; the caller waits for it by that deadline only (the worker's solve stops itself
  at the deadline, see :mod:`planning.optimizer.solve`, and a late answer is dropped);
* ``reassign``: a whole reassignment (MILP, NLP, drops, route fallback, checks);
* ``prepare``: the solvers a flight needs (:meth:`Replanner.prepare_steps`), in order, with a
  progress report per step (``on_progress``: group, label, seconds, done / total);
* ``caps``: a vehicle's autopilot limits.

Deadlines are ``time.perf_counter()`` values: CLOCK_MONOTONIC, the same in both processes.
The worker is always ended: :meth:`ReplanWorker.close` (asks it to stop, joins it, then
terminates and kills it if it does not go), also registered with ``atexit``; the worker itself
leaves with ``os._exit`` so that no solver thread still in native code is unwound by the
interpreter's shutdown (the ``FATAL: exception not rethrown`` abort).
"""

from __future__ import annotations

import atexit
import itertools
import logging
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from planning.mission import Mission

log = logging.getLogger(__name__)

ProgressCallback = Callable[[dict[str, Any]], None]


#: imported once by the forkserver, so that a worker starts without importing them again
PRELOAD = ("planning.replan.worker", "planning.replan.replanner", "casadi", "cvxpy", "numpy")
_context: Any = None


def worker_context() -> Any:
    """The multiprocessing context workers start in: ``forkserver`` preloaded with
    :data:`PRELOAD` (a worker then starts in tens of milliseconds rather than the ~1 s its
    imports take, from the second worker of a process on), ``spawn`` where the platform has
    no forkserver. Neither inherits the flight's threads or sockets."""
    global _context
    if _context is None:
        if "forkserver" in mp.get_all_start_methods():
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(list(PRELOAD))
        else:
            ctx = mp.get_context("spawn")
        _context = ctx
    return _context


class WorkerGone(RuntimeError):
    """The worker process is not running (closed, or it died)."""


class _Pending:
    def __init__(self) -> None:
        self.event = threading.Event()
        self.value: Any = None
        self.error: BaseException | None = None


class ReplanWorker:
    """A worker process with its own :class:`~planning.replan.Replanner` (see the module
    docstring). ``initializer``: a picklable function called first in the worker (tests
    inject a slow solver with it); ``nice``: added to the worker's niceness, so that the
    flight loop wins the cores when both want them."""

    def __init__(self, mission: Mission, settings: Any = None,
                 on_progress: ProgressCallback | None = None,
                 initializer: Callable[[], None] | None = None, nice: int = 0) -> None:
        ctx = worker_context()
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, name="replan-worker", daemon=True,
                                 args=(child, mission, settings, initializer, nice))
        self._send_lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}
        self._ids = itertools.count(1)
        self._closed = False
        self.on_progress = on_progress
        self.started_at = time.perf_counter()
        self._proc.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name="replan-worker-reader",
                                        daemon=True)
        self._reader.start()
        atexit.register(self.close)

    # ---- calls -------------------------------------------------------------------------------
    @property
    def alive(self) -> bool:
        return not self._closed and self._proc.is_alive()

    def submit(self, op: str, *args: Any) -> _Pending:
        """Send ``op(*args)`` to the worker; the answer arrives in the returned handle."""
        if self._closed:
            raise WorkerGone("the replanning worker is closed")
        call_id = next(self._ids)
        pending = self._pending[call_id] = _Pending()
        try:
            with self._send_lock:
                self._conn.send(("call", call_id, op, args))
        except (OSError, EOFError, BrokenPipeError) as exc:
            self._pending.pop(call_id, None)
            raise WorkerGone(f"the replanning worker is gone: {exc}") from None
        return pending

    def call(self, op: str, *args: Any, wait_until: float | None = None) -> Any:
        """``op(*args)`` in the worker, waited for until ``wait_until`` (perf_counter; None:
        no limit); None if not back by then (the answer is dropped when it comes)."""
        try:
            pending = self.submit(op, *args)
        except WorkerGone as exc:
            log.warning("replan worker: %s", exc)
            return None
        timeout = None if wait_until is None else max(0.0, wait_until - time.perf_counter())
        if not pending.event.wait(timeout):
            log.info("replan worker: %s not back by its deadline: dropped", op)
            return None
        if pending.error is not None:
            raise pending.error
        return pending.value

    def solve(self, shape: Any, kwargs: Mapping[str, Any], wait_until: float | None) -> Any:
        return self.call("solve", shape, dict(kwargs), wait_until=wait_until)

    def reassign(self, req: Any, wait_until: float | None) -> Any:
        return self.call("reassign", req, wait_until=wait_until)

    def set_caps(self, vehicle_id: str, caps: Any) -> None:
        try:
            self.submit("caps", vehicle_id, caps)
        except WorkerGone as exc:
            log.warning("replan worker: %s", exc)

    def prepare(self, vehicle_ids: Sequence[str], attrition: bool = True,
                warm: bool = True) -> _Pending:
        """Start building the flight's solvers (progress through ``on_progress``)."""
        return self.submit("prepare", tuple(vehicle_ids), attrition, warm)

    def renice(self, increment: int) -> None:
        """Lower the worker's priority by ``increment`` (its niceness + increment): once the
        mission flies, the flight loop and the vehicles' processes win the cores over it."""
        if increment <= 0 or not self.alive:
            return
        try:
            pid = int(self._proc.pid or 0)
            now = os.getpriority(os.PRIO_PROCESS, pid)
            os.setpriority(os.PRIO_PROCESS, pid, min(19, now + increment))
        except (OSError, ValueError) as exc:
            log.info("replan worker: cannot lower its priority: %s", exc)

    # ---- life cycle --------------------------------------------------------------------------
    def close(self, timeout: float = 3.0) -> None:
        """Stop the worker and wait for it (then terminate, then kill); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            atexit.unregister(self.close)
        except Exception:  # noqa: BLE001 - interpreter shutting down
            pass
        try:
            with self._send_lock:
                self._conn.send(("stop",))
        except (OSError, EOFError, BrokenPipeError, ValueError):
            pass
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout)
        try:
            self._conn.close()
        except OSError:
            pass
        for pending in list(self._pending.values()):
            pending.error = WorkerGone("the replanning worker was closed")
            pending.event.set()
        self._pending.clear()

    def _read(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError, ValueError):
                break
            except Exception:  # noqa: BLE001 - an unpicklable answer: drop it, keep reading
                log.exception("replan worker: unreadable answer")
                continue
            kind = msg[0]
            if kind == "progress":
                callback = self.on_progress
                if callback is not None:
                    try:
                        callback(msg[1])
                    except Exception:  # noqa: BLE001 - a display problem must not stop it
                        log.exception("replan worker: progress callback")
                continue
            if kind == "result":
                _kind, call_id, ok, value = msg
                pending = self._pending.pop(call_id, None)
                if pending is None:
                    continue
                if ok:
                    pending.value = value
                else:
                    pending.error = value
                pending.event.set()
        for pending in list(self._pending.values()):
            pending.error = WorkerGone("the replanning worker ended")
            pending.event.set()
        if not self._closed:
            log.warning("replan worker ended (exit code %s)", self._proc.exitcode)


# ---- the worker process -------------------------------------------------------------------------


def _serve(conn: Any, mission: Mission, settings: Any, initializer: Callable[[], None] | None,
           nice: int) -> None:
    """The worker's main loop: one thread per call (a build and a solve may overlap; the
    replanner serialises the use of each solver itself)."""
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    if initializer is not None:
        initializer()
    from planning.replan.replanner import Replanner

    replanner = Replanner(mission, settings)
    send_lock = threading.Lock()
    pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="worker")

    def send(msg: tuple[Any, ...]) -> None:
        try:
            with send_lock:
                conn.send(msg)
        except (OSError, EOFError, BrokenPipeError, ValueError):
            pass

    def run(call_id: int, op: str, args: tuple[Any, ...]) -> None:
        try:
            value = _dispatch(replanner, op, args, send)
            send(("result", call_id, True, value))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            try:
                send(("result", call_id, False, exc))
            except Exception:  # noqa: BLE001 - an unpicklable exception
                send(("result", call_id, False, RuntimeError(repr(exc))))

    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            if msg[0] == "stop":
                break
            _kind, call_id, op, args = msg
            pool.submit(run, call_id, op, args)
    finally:
        # no interpreter shutdown with solver threads in native code: leave at once
        os._exit(0)


def _dispatch(replanner: Any, op: str, args: tuple[Any, ...],
              send: Callable[[tuple[Any, ...]], None]) -> Any:
    if op == "solve":
        shape, kwargs = args
        return replanner.solve_here(shape, **kwargs)
    if op == "reassign":
        return replanner.reassign_here(args[0])
    if op == "caps":
        replanner.set_caps(*args)
        return None
    if op == "prepare":
        vehicle_ids, attrition, warm = args
        steps = replanner.prepare_steps(vehicle_ids, attrition=attrition, warm=warm)
        t0 = time.perf_counter()
        for i, step in enumerate(steps):
            t1 = time.perf_counter()
            try:
                step.run()
                error = None
            except Exception as exc:  # noqa: BLE001 - reported; that solver builds on demand
                log.exception("prepare %s %s", step.group, step.label)
                error = str(exc)
            send(("progress", {"group": step.group, "label": step.label,
                               "seconds": time.perf_counter() - t1,
                               "elapsed": time.perf_counter() - t0, "index": i + 1,
                               "cpu": time.process_time(),  # the worker's CPU s so far
                               "total": len(steps), "error": error,
                               "last_of_group": i + 1 == len(steps)
                               or steps[i + 1].group != step.group}))
        return time.perf_counter() - t0
    if op == "ping":
        return os.getpid()
    raise ValueError(f"unknown worker call {op!r}")
