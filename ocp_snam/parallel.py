"""Independent tasks in parallel processes: in this process (one worker), a ``spawn`` process pool, or Ray.

IPOPT must never be called from two threads of one process (docs/architecture.md), so there are no thread pools here.
Results come back to the calling process, which handles each one as it arrives (writes a shard, a row, a
progress bar), in completion order; callers that need determinism key their results, never rely on order.

Faults, the same for both executors:

* **The caller dies, the workers die.** Each pool worker asks the kernel for SIGKILL when its parent dies
  (``prctl(PR_SET_PDEATHSIG)``, Linux) and then checks that the parent is still the one that started it (it may
  have died before the call); where ``prctl`` is missing a daemon thread polls ``os.getppid()``. A local Ray that
  ``run_tasks`` starts needs nothing from us: ``ray.init`` starts the GCS, the raylet and its helpers with the same
  ``PR_SET_PDEATHSIG`` (``ray._private.services.start_ray_process``, ``fate_share``; elsewhere a reaper process
  that sees its stdin close), and the task workers, children of the raylet, exit within a second or two of it.
  The raylet's two agents (dashboard, runtime env; no tasks) see it die at once but then wait out a 60 s timeout
  telling the dead GCS, and exit. ``tests/integration/test_parallel_faults.py`` SIGKILLs a caller of each kind
  and checks that the processes it started are gone.
* **A task raises, the caller gets the same exception** (type, message; for a pool the remote traceback is its
  ``__cause__``, for Ray the ``RayTaskError``), at once: the tasks not started are cancelled and the running ones
  killed (pool workers; ``ray.cancel(force=True)`` on a cluster, ``ray.shutdown`` for a Ray started here). An
  exception that does not survive pickling is replaced in the worker by :class:`TaskError` naming its type and
  message.
* **A worker dies** (killed, out of memory, a crash in C): :class:`WorkerDied` names its exit status and the
  unfinished keys; the task is not retried (Ray's ``max_retries=0``), the callers resume instead.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Hashable, Mapping

EXECUTORS = ("process", "ray")
WORKERS = 2     # worker processes when a caller gives none: the two cores of the machines this runs on
PARENT_POLL_S = 0.5     # how often a worker without prctl looks for its parent, and the caller for dead workers


class WorkerDied(RuntimeError):
    """A worker process died while running a task (killed by a signal, out of memory, a crash in C)."""


class TaskError(RuntimeError):
    """Stands for a task's exception that cannot be pickled back to the caller: ``"<type>: <message>"``."""


def check_executor(executor: str, workers: int) -> None:
    """ValueError for an unknown executor or fewer than one worker."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor: expected one of {EXECUTORS}, got {executor!r}")
    if int(workers) < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")


def run_tasks(fn: Callable, tasks: Mapping[Hashable, tuple], workers: int = WORKERS, executor: str = "process",
              on_result: Callable[[Hashable, Any], None] | None = None) -> None:
    """Call ``fn(*args)`` for every ``key: args`` of ``tasks`` and ``on_result(key, result)`` here as each one
    finishes. ``fn`` and its arguments must be picklable (a module-level function). ``executor="process"`` with
    one worker runs in this process; ``"ray"`` starts a local Ray with ``num_cpus = workers`` unless one is
    running or ``RAY_ADDRESS`` names a cluster. The first exception (a task's, or ``on_result``'s) propagates
    once the other tasks are cancelled or killed; a dead worker raises :class:`WorkerDied`. Workers die with
    this process, even when it is killed with SIGKILL (module docstring)."""
    check_executor(executor, workers)
    on_result = on_result or (lambda key, result: None)
    if executor == "ray":
        _ray(fn, tasks, workers, on_result)
    elif workers == 1:
        for key, args in tasks.items():
            on_result(key, fn(*args))
    else:
        _pool(fn, tasks, workers, on_result)


# ---------------------------------------------------------------- in the worker

def _call(fn: Callable, args: tuple) -> Any:
    """``fn(*args)`` in a worker; an exception that would not come back through pickle as itself (its type and
    message) is replaced by :class:`TaskError`."""
    try:
        return fn(*args)
    except Exception as exc:
        if _survives_pickle(exc):
            raise
        import traceback

        raise TaskError(f"{type(exc).__module__}.{type(exc).__qualname__}: {exc}\n\n"
                        + "".join(traceback.format_exception(exc))) from None


def _survives_pickle(exc: BaseException) -> bool:
    import pickle

    try:
        back = pickle.loads(pickle.dumps(exc))
    except Exception:
        return False
    return type(back) is type(exc) and str(back) == str(exc)


def _set_pdeathsig() -> bool:
    """``prctl(PR_SET_PDEATHSIG, SIGKILL)`` for this process; False where there is no such call."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
        prctl.restype = ctypes.c_int
        prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
        return prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0          # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError, TypeError):
        return False


def _kill_self() -> None:
    os.kill(os.getpid(), getattr(signal, "SIGKILL", signal.SIGTERM))
    os._exit(1)     # where a signal does not end the process at once


def _watch_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """Kill this process as soon as its parent is no longer ``parent_pid`` (a daemon thread's loop)."""
    while os.getppid() == parent_pid:
        time.sleep(poll_s)
    _kill_self()


def _die_with_parent(parent_pid: int) -> None:
    """Pool worker initializer: this process dies with ``parent_pid``. The kernel's signal goes on the death of
    the parent *thread* that spawned the worker; the pool spawns from the thread that submits, which waits in
    ``_pool`` until the pool is gone."""
    if not _set_pdeathsig():
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="parent-watch").start()
    if os.getppid() != parent_pid:      # the parent died before prctl: no signal will come
        _kill_self()


# ---------------------------------------------------------------- in the caller

def _exitcode(p) -> int | None:
    try:
        return p.exitcode
    except ValueError:      # closed
        return None


def _exit_status(code: int | None) -> str:
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _died(how: str, unfinished: list) -> WorkerDied:
    shown = ", ".join(repr(k) for k in unfinished[:5]) + (", ..." if len(unfinished) > 5 else "")
    return WorkerDied(f"a worker process died ({how}); {len(unfinished)} task(s) unfinished: {shown}")


def _any_ended(procs: list) -> bool:
    """Whether one of the worker processes ``procs`` has ended (without reaping it)."""
    from multiprocessing.connection import wait as wait_ready

    try:
        return bool(wait_ready([p.sentinel for p in procs], timeout=0))
    except (ValueError, OSError):       # closed by the pool: it knows
        return False


def _pool(fn, tasks, workers, on_result) -> None:
    import multiprocessing as mp
    import queue
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_die_with_parent, initargs=(os.getpid(),))
    procs: list = []
    finished = False

    def died(cause: BaseException | None) -> WorkerDied:
        time.sleep(0.1)                                    # let the exit statuses arrive
        dead = [p for p in procs if _exitcode(p) is not None]
        first = [p for p in dead if p.exitcode != -signal.SIGTERM] or dead    # the pool SIGTERMs the others
        how = "; ".join(f"pid {p.pid} {_exit_status(p.exitcode)}" for p in first) or "no exit status"
        exc = _died(how, [futs[g] for g in futs if not g.done() or g.exception() is not None])
        exc.__cause__ = cause
        return exc

    try:
        # each future reports itself on a queue when done: waiting on the set of pending futures instead costs
        # O(pending) per wake-up (concurrent.futures.wait installs a waiter on every one), which for the 8 000
        # episodes of an evaluation took a tenth of the machine in this process
        finished_q: queue.SimpleQueue = queue.SimpleQueue()
        futs = {}
        for key, args in tasks.items():
            f = ex.submit(_call, fn, args)
            futs[f] = key
            f.add_done_callback(finished_q.put)
        procs = list(getattr(ex, "_processes", {}).values())     # spawned by now; the pool forgets them when broken
        for _ in range(len(futs)):
            while True:
                try:
                    f = finished_q.get(timeout=PARENT_POLL_S)
                    break
                except queue.Empty:
                    if _any_ended(procs):
                        # a worker has ended and the pool has not noticed: it watches the workers it knew when it
                        # last woke up, and a worker spawned after that (they come up one per submit) is not
                        # among them
                        raise died(None) from None
            try:
                result = f.result()
            except BrokenProcessPool as exc:
                if exc.__cause__ is not None:          # a result that does not unpickle: its own message
                    raise
                raise died(exc) from exc
            on_result(futs[f], result)
        finished = True
    finally:
        if not finished:
            for p in procs:
                try:
                    if p.exitcode is None:
                        p.kill()
                except ValueError:      # closed by the pool
                    pass
        ex.shutdown(wait=True, cancel_futures=not finished)


def _ray(fn, tasks, workers, on_result) -> None:
    import ray
    from ray import exceptions as rex

    died = tuple(getattr(rex, n) for n in ("WorkerCrashedError", "NodeDiedError", "OutOfMemoryError",
                                            "LocalRayletDiedError") if hasattr(rex, n))
    started = not ray.is_initialized()
    if started:
        kw = dict(address=os.environ["RAY_ADDRESS"]) if os.environ.get("RAY_ADDRESS") else dict(num_cpus=workers)
        ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **kw)
    pending: list = []
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_call).options(name=getattr(fn, "__qualname__", "task"))
        refs = {remote.remote(fn, args): key for key, args in tasks.items()}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                try:
                    result = ray.get(r)
                except rex.RayTaskError as exc:
                    if isinstance(exc.cause, BaseException) and not isinstance(exc.cause, rex.RayError):
                        raise exc.cause from exc    # the task's own exception; the RayTaskError holds the traceback
                    raise
                except died as exc:
                    raise _died(f"{type(exc).__name__}: {exc}", [refs[r]] + [refs[p] for p in pending]) from exc
                on_result(refs[r], result)
    finally:
        if pending and not started:     # tasks left on a Ray we joined; a Ray we started goes with shutdown
            for r in pending:
                try:
                    ray.cancel(r, force=True)
                except Exception:
                    pass
        if started:
            ray.shutdown()
