"""Tables and learning curves of the deep-RL baselines' runs (issue 18; paper/rl_runs.sh writes the runs).

    python paper/rl_table.py [--runs runs/rl] [--out paper/results/rl] [--exp1 paper/results/exp1/sensed]
                             [--dungeon paper/results/dungeon] [--learner paper/results/learner/curve/curve.csv]

For every run folder ``RUNS/TASK/REGIME/ALGO-PARAM/seedK`` (``ocp-snam rl train`` with ``--snapshots``, then the
harness's evaluations in ``val/STEPS`` and ``eval/SPLIT``) it reads:

* the training cost from stable-baselines3's ``progress.csv``: environment steps (``time/total_timesteps``), wall
  time (``time/time_elapsed``, s, summed over the resumed parts, since stable-baselines3 restarts its clock) and the
  updates stable-baselines3 counts (``train/n_updates``: PPO counts epochs over a rollout, SAC gradient steps,
  TRPO policy steps); for the velocity regression (``vreg-kin``) its gradient steps and ``wall_s``, with no
  environment step, and its snapshots (the learning curve's points) are counted in gradient steps;
* the learning curve: success and SPL on the validation episodes of each snapshot, and the first snapshot at which
  success >= 0.8 and SPL >= 0.7 (the issue's sample-efficiency threshold), or none within the budget;
* the held-out results of the final model: success, SPL, path length, minimum clearance, collisions (episode rows).

Only runs whose evaluations are complete count; the others are listed as in progress with their steps so far.
GRL-SNAM's rows on the same held-out scenes come from ``--exp1`` (the fixed-weight online loop, seed 0, 20 x 5) and
``--dungeon`` (the 200 test maps), and its learning curve against gradient steps from ``--learner``. Writes
``results.md``, ``runs.csv`` and ``curves.png`` under ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from ocp_snam.io import atomic_path

SPLITS = {"ring": ("test-id", "test-ood"), "dungeon": ("test",)}
METRICS = ("success", "spl", "path_length", "min_clearance", "collisions")
THRESHOLD = (0.8, 0.7)          # success, SPL
PARTIAL_LOG = 20480             # a log whose first row is past the first checkpoint (20 000 steps) lacks a part


def rows_of(path: Path) -> list[dict]:
    """The episode rows of an evaluation folder (its ``episodes.csv``), or [] when it is missing."""
    f = path / "episodes.csv"
    return list(csv.DictReader(open(f))) if f.is_file() else []


def value(r: dict, k: str) -> float:
    v = r.get(k, "nan")
    return float(v == "True") if v in ("True", "False") else float(v)


def mean_se(rows: list[dict], k: str) -> tuple[float, float]:
    """Mean and standard error of column ``k`` over ``rows`` (finite values)."""
    v = np.array([value(r, k) for r in rows], float)
    v = v[np.isfinite(v)]
    if not len(v):
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else 0.0


def training(run: Path) -> dict:
    """Environment steps, wall time (s) and updates of the last line of ``progress.csv`` that has each, and the steps
    of its first line (``logged_from``: a run resumed before 2026-12-25 kept only its log from its last resume, so
    its wall time covers that part). A velocity regression (``ocp-snam rl regress``) takes no environment step:
    its updates are its gradient steps."""
    out = {"steps": math.nan, "wall_s": math.nan, "updates": math.nan, "logged_from": 0.0}
    f = run / "progress.csv"
    if not f.is_file():
        return out
    vreg = run.parent.name.startswith("vreg-")
    cols = ((("updates", "step"), ("wall_s", "wall_s")) if vreg else
            (("steps", "time/total_timesteps"), ("wall_s", "time/time_elapsed"), ("updates", "train/n_updates")))
    if vreg:
        out["steps"] = 0.0
    base, last = 0.0, math.nan    # stable-baselines3 restarts its clock at each learn call: add the ended parts
    for r in csv.DictReader(open(f)):
        for k, col in cols:
            if not r.get(col):
                continue
            v = float(r[col])
            if k == "steps" and math.isnan(out["steps"]):
                out["logged_from"] = v
            if k == "wall_s" and not vreg:
                if v < last:
                    base += last
                last = v
                v += base
            out[k] = v
    return out


def wall_cell(r: dict) -> str:
    """The wall-time cell (min) of a run's row; a lower bound, with the step its log starts at, when the log lacks
    the run's first part (:func:`training`'s ``logged_from`` beyond the first checkpoint)."""
    wall = f"{r['wall_s'] / 60:.1f}"
    return wall if r.get("logged_from", 0.0) <= PARTIAL_LOG else f"≥ {wall} (log from {r['logged_from']:,.0f} steps)"


def curve(run: Path) -> list[tuple[int, int, float, float, float, float]]:
    """``(steps, episodes, success, se, SPL, se)`` of every evaluated snapshot, by steps."""
    pts = []
    for d in sorted((run / "val").glob("*"), key=lambda p: int(p.name) if p.name.isdigit() else -1):
        rows = rows_of(d)
        if d.name.isdigit() and rows:
            pts.append((int(d.name), len(rows), *mean_se(rows, "success"), *mean_se(rows, "spl")))
    return pts


def reached(pts) -> float:
    """The first snapshot's steps with success >= 0.8 and SPL >= 0.7 (NaN: not within the snapshots)."""
    return next((float(s) for s, _, su, _, spl, _ in pts if su >= THRESHOLD[0] and spl >= THRESHOLD[1]), math.nan)


def collect(root: Path) -> list[dict]:
    """One dict per run folder (module docstring)."""
    out = []
    for run in sorted(root.glob("*/*/*/seed*")):
        task, regime, method = run.parts[-4], run.parts[-3], run.parts[-2]
        rec = dict(task=task, regime=regime, method=method, seed=int(run.name[4:]), **training(run))
        pts = curve(run)
        rec["curve"], rec["to_threshold"] = pts, reached(pts)
        rec["held_out"] = {sp: rows_of(run / "eval" / sp) for sp in SPLITS[task]}
        expected = {"test-id": 100, "test-ood": 100, "test": 200}
        rec["done"] = all(len(v) == expected[sp] for sp, v in rec["held_out"].items())
        out.append(rec)
    return out


def fmt(m: float, se: float, digits: int = 3) -> str:
    return "-" if not math.isfinite(m) else f"{m:.{digits}f} ± {se:.{digits}f}"


def grl_rows(exp1: Path, dungeon: Path) -> dict:
    """GRL-SNAM's (fixed weights) held-out episode rows by split: the ring's of ``exp1``, the dungeon test maps'
    of ``dungeon`` (paper/results/dungeon: every method on the 200 test maps, one episode each)."""
    out = {sp: [r for r in rows_of(exp1 / sp) if r["method"] == "grl-snam"] for sp in SPLITS["ring"]}
    out["test"] = [r for r in rows_of(dungeon) if r["method"] == "grl-snam"]
    return out


def held_out_cells(by_split: dict, task: str) -> list[str]:
    """Success, SPL, least clearance and collisions (mean ± standard error) of the episode rows ``by_split`` for
    each held-out split of ``task``: one table row's cells."""
    return [cell for sp in SPLITS[task] for cell in
            (fmt(*mean_se(by_split[sp], "success")), fmt(*mean_se(by_split[sp], "spl")),
             fmt(*mean_se(by_split[sp], "min_clearance")), fmt(*mean_se(by_split[sp], "collisions"), 2))]


def markdown(recs: list[dict], grl: dict, learner: Path | None) -> str:
    lines = ["# Deep-RL baselines (issue 18): results of `paper/rl_runs.sh`", "",
             "Written by `python paper/rl_table.py`. ± one standard error over the episodes (per run) or over the "
             "seeds' means (pooled rows). Validation: train split, seed 99, 10 x 2 scenes (ring); train maps 1-20 "
             "(dungeon, maps the policies trained on). Held out: the scenes of paper/results/exp1 (seed 0, 20 x 5 "
             "per split) and the 200 dungeon test maps.", ""]
    done = [r for r in recs if r["done"]]
    going = [r for r in recs if not r["done"]]
    for task in ("ring", "dungeon"):
        mine = [r for r in done if r["task"] == task]
        if not mine:
            continue
        lines += [f"## {task}: held-out results per run", ""]
        head = ["method", "regime", "seed", "env steps", "updates", "wall (min)", "steps to 80% / 0.7"]
        for sp in SPLITS[task]:
            head += [f"{sp} {k}" for k in ("success", "SPL", "min clr", "collisions")]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in mine:
            cells = [r["method"], r["regime"], str(r["seed"]), f"{r['steps']:.0f}", f"{r['updates']:.0f}",
                     wall_cell(r),
                     "not reached" if not math.isfinite(r["to_threshold"]) else f"{r['to_threshold']:.0f}"]
            lines.append("| " + " | ".join(cells + held_out_cells(r["held_out"], task)) + " |")
        if all(grl.get(sp) for sp in SPLITS[task]):
            source = "exp1" if task == "ring" else "paper/results/dungeon"
            cells = [f"grl-snam (fixed weights, {source})", "online", "-", "-", "-", "-", "-"]
            lines.append("| " + " | ".join(cells + held_out_cells(grl, task)) + " |")
        if any(r["method"].startswith("vreg-") for r in mine):
            lines += ["", "vreg-kin (the velocity regression) takes no environment step: its updates, snapshots and "
                      "steps to the threshold are gradient steps on the reference pairs."]
        lines.append("")
        lines += [f"## {task}: learning curves (validation success / SPL at each snapshot)", ""]
        for r in mine:
            pts = ", ".join(f"{s:,}: {su:.2f} / {spl:.2f}" for s, _, su, _, spl, _ in r["curve"])
            lines.append(f"- {r['method']} {r['regime']} seed {r['seed']}: {pts}")
        lines.append("")
    if learner is not None and learner.is_file():
        pts = list(csv.DictReader(open(learner)))
        lines += ["## GRL-SNAM's navigator against its gradient steps (paper/results/learner/curve)", "",
                  ", ".join(f"{p.get('step')}: {float(p.get('success', 'nan')):.2f} / {float(p.get('spl', 'nan')):.2f}"
                            for p in pts), ""]
    if going:
        lines += ["## In progress (not counted above)", ""]
        for r in going:
            n = {sp: len(v) for sp, v in r["held_out"].items()}
            lines.append(f"- {r['task']} {r['regime']} {r['method']} seed {r['seed']}: {r['steps']:.0f} environment "
                         f"steps trained, {len(r['curve'])} snapshots evaluated, held-out episodes {n}")
        lines.append("")
    return "\n".join(lines)


def figure(recs: list[dict], path: Path) -> None:
    """Validation success and SPL against environment steps, one line per run."""
    from ocp_snam.plotting.style import pyplot, save

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for r in recs:
        if not r["curve"]:
            continue
        s = [p[0] for p in r["curve"]]
        label = f"{r['task'][0]}:{r['method']}:{r['regime'][0]}:{r['seed']}"
        label += " (gradient steps)" if r["method"].startswith("vreg-") else ""
        axes[0].plot(s, [p[2] for p in r["curve"]], marker="o", label=label)
        axes[1].plot(s, [p[4] for p in r["curve"]], marker="o", label=label)
    for ax, name, line in ((axes[0], "validation success", THRESHOLD[0]), (axes[1], "validation SPL", THRESHOLD[1])):
        ax.set_xscale("log")
        ax.axhline(line, color="k", lw=0.8, ls="--")
        ax.set_xlabel("environment steps (gradient steps for vreg)")
        ax.set_ylabel(name)
        ax.set_ylim(-0.02, 1.02)
    axes[1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    save(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", default="runs/rl")
    ap.add_argument("--out", default="paper/results/rl")
    ap.add_argument("--exp1", default="paper/results/exp1/sensed")
    ap.add_argument("--learner", default="paper/results/learner/curve/curve.csv")
    ap.add_argument("--dungeon", default="paper/results/dungeon",
                    help="the dungeon evaluation folder with GRL-SNAM's rows on the 200 test maps")
    a = ap.parse_args(argv)
    root = Path(a.runs)
    if not root.is_dir():
        print(f"error: --runs: {root} is not a folder (paper/rl_runs.sh writes it)", file=sys.stderr)
        return 2
    recs = collect(root)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "results.md") as tmp:
        tmp.write_text(markdown(recs, grl_rows(Path(a.exp1), Path(a.dungeon)), Path(a.learner)))
    with atomic_path(out / "runs.csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["task", "regime", "method", "seed", "env_steps", "updates", "wall_s", "logged_from",
                        "steps_to_threshold", "done"] + [f"{sp}_{k}" for sp in ("test-id", "test-ood", "test") for k in METRICS])
            for r in recs:
                vals = [mean_se(r["held_out"].get(sp, []), k)[0] for sp in ("test-id", "test-ood", "test")
                        for k in METRICS]
                w.writerow([r["task"], r["regime"], r["method"], r["seed"], r["steps"], r["updates"], r["wall_s"],
                            r["logged_from"], r["to_threshold"], r["done"]] + vals)
    figure(recs, out / "curves.png")
    print(f"{len(recs)} runs ({sum(r['done'] for r in recs)} complete); wrote {out}/results.md, runs.csv, curves.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
