"""Benchmark: the calling process's cost of :func:`ocp_snam.parallel.run_tasks` on a spawn pool, against the
previous code path, in one run.

``evaluate`` hands every episode of a run to one pool at once (8 000 for one split of the paper's protocol), and
its process handles each result as it arrives. The previous loop waited with ``concurrent.futures.wait(pending,
FIRST_COMPLETED)``, which installs and removes a waiter on every pending future at each wake-up: O(pending) per
result, O(n^2) in all (:func:`previous_pool`, kept here as the baseline). The current one gets each finished
future from a queue its done-callback fills: O(1) per result.

Both run ``--tasks`` tasks that each sleep ``--sleep`` seconds (a stand-in for an episode: the workers' own work
is the same for both) on ``--workers`` spawn workers, alternated ``--repeats`` times. Checks first: both hand
back every key exactly once with its result. Printed: per variant the median CPU seconds of the calling process
(what it takes from the workers on a machine with as many cores as workers) and the median wall seconds, and the
ratios.

    python bench/pool.py [--tasks 4000] [--sleep 0.004] [--workers 2] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time


def nap(key: int, seconds: float) -> int:
    """A task: sleep, then return the key."""
    time.sleep(seconds)
    return key


def previous_pool(fn, tasks, workers, on_result) -> None:
    """The pool loop before 2026-12-25 (ocp_snam.parallel._pool's waiting, without its fault handling, which
    this benchmark never triggers)."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from ocp_snam.parallel import PARENT_POLL_S, _call

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(_call, fn, args): key for key, args in tasks.items()}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, timeout=PARENT_POLL_S, return_when=FIRST_COMPLETED)
            for f in done:
                on_result(futs[f], f.result())


def current_pool(fn, tasks, workers, on_result) -> None:
    """The current path: :func:`ocp_snam.parallel.run_tasks` on a spawn pool."""
    from ocp_snam.parallel import run_tasks

    run_tasks(fn, tasks, workers, "process", on_result)


def timed(variant, n: int, sleep: float, workers: int) -> tuple[float, float, dict]:
    """``(CPU s of this process, wall s, results)`` of one run of ``variant``."""
    tasks = {k: (k, sleep) for k in range(n)}
    got: dict = {}

    def keep(key, result):
        if key in got:
            raise RuntimeError(f"key {key} handed back twice")
        got[key] = result

    c0, w0 = time.process_time(), time.perf_counter()
    variant(nap, tasks, workers, keep)
    return time.process_time() - c0, time.perf_counter() - w0, got


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=4000)
    ap.add_argument("--sleep", type=float, default=0.004)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    variants = {"previous (wait on the pending set)": previous_pool, "current (done-callback queue)": current_pool}
    runs: dict = {k: [] for k in variants}
    for _ in range(a.repeats):
        for name, fn in variants.items():
            cpu, wall, got = timed(fn, a.tasks, a.sleep, a.workers)
            if got != {k: k for k in range(a.tasks)}:
                print(f"check failed: {name} handed back {len(got)} of {a.tasks} results, or wrong ones")
                return 1
            runs[name].append((cpu, wall))
    print(f"{a.tasks} tasks of {a.sleep * 1e3:g} ms on {a.workers} spawn workers, {a.repeats} alternated repeats "
          f"(os.cpu_count() = {os.cpu_count()}); every key handed back once with its result")
    med = {}
    for name, r in runs.items():
        med[name] = (statistics.median(c for c, _ in r), statistics.median(w for _, w in r))
        print(f"  {name:36s} calling process {med[name][0]:6.2f} CPU s, wall {med[name][1]:6.2f} s")
    (pc, pw), (cc, cw) = med.values()
    print(f"ratio previous / current: calling process CPU {pc / cc:.2f}x, wall {pw / cw:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
