"""Profile: where one ``evaluate`` episode's time goes, per method (docs/performance.md).

For each method, the episodes of ``--pairs`` seeded scenes of one split run through the harness's own task
(:func:`ocp_snam.evaluation.harness.episode_task`: the runner, then the metrics), once unprofiled for the wall
time and once under cProfile. The profile is summarised twice: by *area* (the package module a function lives
in, or the library: numpy, scipy, casadi, osqp, torch) on self time, and as the functions with the largest
self time, each with its cumulative share. One process, one thread; the first episode of each method is a warm-up and
is not counted (imports, JIT-free caches such as solver builds).

    python bench/episode_profile.py [--split test-id] [--pairs 3] [--seed 0] [--methods a,b] [--top 8]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from collections import defaultdict
from pathlib import Path

# this folder's scripts share names with packages ("references"): keep the folder off the path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

LIBRARIES = ("numpy", "scipy", "casadi", "osqp", "torch", "heapq", "h5py")


def area(filename: str) -> str:
    """The area a profiled function belongs to: ``ocp_snam.<subpackage>``, a library name, or ``python``."""
    parts = Path(filename).parts
    if "ocp_snam" in parts:
        i = parts.index("ocp_snam")
        sub = parts[i + 1] if len(parts) > i + 2 else Path(parts[-1]).stem
        return f"ocp_snam.{sub}"
    for lib in LIBRARIES:
        if lib in parts or filename.startswith(f"<{lib}") or f"/{lib}/" in filename:
            return lib
    return "python"


def profile_method(method: str, scenes, settings) -> dict:
    """``{wall_s (per episode, median), steps (median), areas {area: share}, top [(self share, cumulative share,
    name)]}`` of the episodes of ``scenes`` (the first one a warm-up)."""
    from ocp_snam.evaluation.harness import episode_task

    episode_task(method, scenes[0].to_dict(), settings)           # warm-up: imports, solver builds
    walls, steps = [], []
    for sc in scenes[1:]:
        t = time.perf_counter()
        row = episode_task(method, sc.to_dict(), settings)
        walls.append(time.perf_counter() - t)
        steps.append(row.get("steps", np.nan))
    prof = cProfile.Profile()
    prof.enable()
    for sc in scenes[1:]:
        episode_task(method, sc.to_dict(), settings)
    prof.disable()
    st = pstats.Stats(prof)
    total = sum(v[2] for v in st.stats.values())                   # self time of everything
    areas: dict = defaultdict(float)
    for (fn, _, _), v in st.stats.items():
        areas[area(fn)] += v[2]
    top = []
    for (fn, line, name), v in st.stats.items():
        parts = Path(fn).parts
        short = (f"{'.'.join(Path(fn).with_suffix('').parts[parts.index('ocp_snam'):])}:{name}"
                 if "ocp_snam" in parts else f"{area(fn)}:{name}")
        top.append((v[2] / total, v[3] / total, short))
    top.sort(reverse=True)
    return dict(wall_s=float(np.median(walls)), steps=float(np.nanmedian(steps)) if steps else np.nan,
                areas={k: v / total for k, v in sorted(areas.items(), key=lambda kv: -kv[1])}, top=top)


def main(argv=None) -> int:
    from ocp_snam.evaluation.methods import available
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.procedural import generate_scenes

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--split", default="test-id")
    ap.add_argument("--pairs", type=int, default=3, help="scenes per method (the first is a warm-up)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", default=",".join(available()))
    ap.add_argument("--top", type=int, default=8, help="functions listed per method (by self time)")
    a = ap.parse_args(argv)
    settings = Settings()
    scenes = generate_scenes(a.split, a.pairs, a.seed, pairs_per_env=a.pairs, settings=settings)
    print(f"{a.split}, seed {a.seed}: {a.pairs - 1} profiled episodes per method (one warm-up), one process")
    for method in a.methods.split(","):
        r = profile_method(method, scenes, settings)
        shares = ", ".join(f"{k} {100 * v:.0f}%" for k, v in list(r["areas"].items())[:6] if v >= 0.02)
        print(f"\n{method}: median {r['wall_s']:.3f} s per episode, {r['steps']:.0f} steps "
              f"({1e3 * r['wall_s'] / max(r['steps'], 1):.2f} ms per step)")
        print(f"  self time by area: {shares}")
        print("  self  cumul  function (largest self time first)")
        for own, cum, name in r["top"][:a.top]:
            print(f"  {100 * own:4.1f}%  {100 * cum:4.0f}%  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
