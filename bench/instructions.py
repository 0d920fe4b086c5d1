"""Benchmark: instructions per episode of each ring method, this working tree against a git revision, counted by
callgrind (``valgrind --tool=callgrind``), and the episode rows of both compared.

On a shared machine wall and CPU times of the same code move by up to 50 % between consecutive runs
(docs/performance.md); an instruction count does not move with the load (the same code from two checkouts:
355.5 and 355.0 M instructions an episode of ``fixed``, 0.14 % apart, the checkouts' paths differing). It is
not time (instructions differ in cost), so it measures an exact change's effect on the work done, beside the
timed benches, not instead of them.

For each method and each variant (``--base REV``, checked out into a temporary git worktree, and this working
tree), a child Python under callgrind runs ``--episodes`` harness episodes (``episode_task``: the runner and the
metrics) on seeded scenes of ``--split``, after one warm-up episode; a second child runs the warm-up alone, and
the difference of the two counts is the episodes' instructions. The children run two at a time (callgrind slows
Python about 50x: a few minutes per method). Each child writes its episode rows; the script fails (exit status
1) when a row differs between the variants, timing columns aside, before it prints any count.

    python bench/instructions.py --base REV [--methods grl-snam,pf,dwa] [--split test-id] [--seed 3] [--episodes 2]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from protocol import differences      # (importing it also keeps this folder, whose scripts shadow packages, off the path)

ROOT = Path(__file__).resolve().parents[1]


def child(method: str, split: str, seed: int, n_scenes: int, episodes: int, rows_out: str) -> None:
    """The measured workload (run under callgrind): ``n_scenes`` seeded scenes (the same in every child), one
    warm-up episode on the first, then ``episodes`` episodes of ``method``; their rows to ``rows_out`` (JSON)."""
    from ocp_snam.evaluation.harness import episode_task
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.procedural import generate_scenes

    s = Settings()
    scenes = generate_scenes(split, n_scenes, seed, pairs_per_env=1, settings=s)
    episode_task(method, scenes[0].to_dict(), s)                  # imports, caches, first-call costs
    rows = [episode_task(method, sc.to_dict(), s) for sc in scenes[:episodes]]
    Path(rows_out).write_text(json.dumps(rows, default=float))


def count(variant: Path, method: str, a: argparse.Namespace, episodes: int, work: Path) -> tuple[int, list]:
    """Instructions (Ir) of a child of ``variant`` (a source tree) running ``episodes`` episodes, and its rows."""
    tag = f"{variant.name}_{method}_{episodes}"
    rows_out, cg_out = work / f"{tag}.json", work / f"{tag}.cg"
    env = dict(os.environ, PYTHONPATH=str(variant), OMP_NUM_THREADS="1")
    cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg_out}", sys.executable, str(Path(__file__)),
           "--child", method, a.split, str(a.seed), str(a.episodes), str(episodes), str(rows_out)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=variant)
    m = re.search(r"Collected\s*:\s*([\d,]+)", out.stderr)
    if out.returncode != 0 or m is None:
        raise RuntimeError(f"{tag}: the child failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
    return int(m.group(1).replace(",", "")), json.loads(rows_out.read_text())


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        m, split, seed, n_scenes, n, out = argv[1:7]
        child(m, split, int(seed), int(n_scenes), int(n), out)
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the git revision to compare this working tree against")
    ap.add_argument("--methods", default="grl-snam,fixed,pf,cbf,dwa,astar-deformable")
    ap.add_argument("--split", default="test-id")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=2)
    a = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("valgrind is not installed (Debian's package valgrind)", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="instructions_"))
    base = work / "base"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), a.base], check=True)
    try:
        methods = a.methods.split(",")
        jobs = [(v, m, n) for m in methods for v in (base, ROOT) for n in (0, a.episodes)]
        with ThreadPoolExecutor(2) as pool:
            got = dict(zip(jobs, pool.map(lambda j: count(j[0], j[1], a, j[2], work), jobs)))
        # the rows as evaluate writes them (text, NaN as "nan"), compared as bench/protocol.py compares two runs
        text = lambda rows: [{k: str(v) for k, v in r.items()} for r in rows]  # noqa: E731
        bad = [f"{m}: {d}" for m in methods
               for d in differences(text(got[(ROOT, m, a.episodes)][1]), text(got[(base, m, a.episodes)][1]))]
        if bad:
            print(f"episode rows differ from {a.base}'s:\n  " + "\n  ".join(bad), file=sys.stderr)
            return 1
        print(f"{a.split} seed {a.seed}, {a.episodes} episodes per method (after a warm-up), rows equal to "
              f"{a.base}'s; millions of instructions per episode (callgrind):")
        print(f"{'method':18s} {'base':>10s} {'this tree':>10s} {'ratio':>7s}")
        for m in methods:
            per = [(got[(v, m, a.episodes)][0] - got[(v, m, 0)][0]) / a.episodes / 1e6 for v in (base, ROOT)]
            print(f"{m:18s} {per[0]:10.1f} {per[1]:10.1f} {per[0] / per[1]:7.3f}")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
