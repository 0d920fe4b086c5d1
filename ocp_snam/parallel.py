"""Independent tasks in parallel processes: in this process (one worker), a ``spawn`` process pool, or Ray.

IPOPT must never be called from two threads of one process (docs/architecture.md), so there are no thread pools here.
Results come back to the calling process, which handles each one as it arrives (writes a shard, a row, a
progress bar), in completion order; callers that need determinism key their results, never rely on order.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Hashable, Mapping

EXECUTORS = ("process", "ray")
WORKERS = 2     # worker processes when a caller gives none: the two cores of the machines this runs on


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
    running or ``RAY_ADDRESS`` names a cluster. A task's exception propagates (after the pool shuts down)."""
    check_executor(executor, workers)
    on_result = on_result or (lambda key, result: None)
    if executor == "ray":
        _ray(fn, tasks, workers, on_result)
    elif workers == 1:
        for key, args in tasks.items():
            on_result(key, fn(*args))
    else:
        _pool(fn, tasks, workers, on_result)


def _pool(fn, tasks, workers, on_result) -> None:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(fn, *args): key for key, args in tasks.items()}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                on_result(futs[f], f.result())


def _ray(fn, tasks, workers, on_result) -> None:
    import ray

    started = not ray.is_initialized()
    if started:
        kw = dict(address=os.environ["RAY_ADDRESS"]) if os.environ.get("RAY_ADDRESS") else dict(num_cpus=workers)
        ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **kw)
    try:
        remote = ray.remote(num_cpus=1)(fn)
        refs = {remote.remote(*args): key for key, args in tasks.items()}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                on_result(refs[r], ray.get(r))
    finally:
        if started:
            ray.shutdown()
