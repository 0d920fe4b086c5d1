"""Velocity regression, the paper's within-framework variant (subsec:rl_baselines, "same data, different learning
rule"; issue 18; docs/rl.md): the Kin action of the RL environments fitted by least squares to the reference
data's velocities, with the deep-RL baselines' observation and encoder, in place of GRL-SNAM's Hamiltonian-
structured supervision.

**Data.** Every knot ``k`` of every certified problem of a reference file (``references generate``; the
learner's data, :func:`learners.data.read_windows` with H = 1) is one pair: the observation of the task's
environment (:meth:`learners.rl.base.TaskEnv.observation_at`) of the problem's robot at the knot's state ``x_k``,
with the velocity it arrived with (``u_{k-1}``, zero at the first knot), aiming at the problem's goal (its stage
exit) among the problem's obstacles; the target is the Kin action (:meth:`kin_action` of the environment) of the
knot's own velocity ``u_k``. Train and validation pairs are split by scene (``learner.val_fraction``, seeded), as
the learner's windows.

**Model and loss.** A stable-baselines3 PPO policy with the set encoder (:func:`learners.rl.train.policy_kwargs`):
its mean action (features, actor network, action head) is fitted by the mean squared error to the targets with
Adam (``learner.lr``), clipping at ``learner.clip``, batches of ``rl.vreg_batch`` pairs; the policy's log standard
deviation and value network are not trained (a deterministic policy uses the mean only). The batches of epoch
``e`` are a permutation seeded by ``(seed, e)``, so a resumed run draws the same batches as an uninterrupted one.

**Run folder** (as ``rl train``'s, so that the harness runs it as the method ``vreg-kin`` with ``--checkpoint``):
``run.json`` (``algo`` ``vreg``), ``model.zip`` (a PPO model file), ``state.pt`` (the optimiser's state and the
step, atomically with the model), ``progress.csv`` (step, train and validation MSE, and ``wall_s``, the seconds
of gradient steps so far over every resumed part), ``curves.png``, and
``snapshots/model_K.zip`` after ``K`` gradient steps (the learning curve's points).
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from learners.rl.train import CONFIG, MODEL, SNAPSHOTS, TASKS, policy_kwargs, snapshot_path

ALGO = "vreg"
STATE, PROGRESS = "state.pt", "progress.csv"


def environment(task: str, settings, source):
    """The environment of ``task`` (kin parameterisation, stagewise) that fixes the observation and the Kin action;
    ``source`` its train scenes folder (ring) or train maps folder (dungeon). Only its spaces and constants are
    used: the regression never steps it."""
    if task == "ring":
        from learners.rl.ring_env import RingEnv

        return RingEnv(scenes=source, regime="stagewise", param="kin", settings=settings)
    from learners.rl.dungeon_env import DungeonEnv

    return DungeonEnv(maps=source, regime="stagewise", param="kin", settings=settings)


def pairs(refs, env, settings) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``(obs (n, D) float32, actions (n, 2) float32, scenes (n,))``: the regression's pairs of the reference file
    ``refs`` (module docstring) in the observation and action of ``env`` (:func:`environment`), and the scene
    each came from."""
    from learners.data import read_windows

    obs, act, scenes = [], [], []
    for w in read_windows(refs, 1, settings):
        v_in = w.p0[:2] / w.robot.mass[:2]
        obs.append(env.observation_at(w.robot, w.q_ref[0], v_in, w.goal, w.obstacles))
        act.append(env.kin_action(w.v_ref[0][:2]))
        scenes.append(w.scene)
    if not obs:
        raise ValueError(f"{refs} holds no certified problem")
    return np.asarray(obs, np.float32), np.asarray(act, np.float32), scenes


def split(scenes: list[str], val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the train and validation pairs, no scene in both (the learner's split,
    :func:`learners.data.split_by_scene`)."""
    from types import SimpleNamespace

    from learners.data import split_by_scene

    items = [SimpleNamespace(scene=s, i=i) for i, s in enumerate(scenes)]
    tr, va = split_by_scene(items, val_fraction, seed)
    return np.array([x.i for x in tr], int), np.array([x.i for x in va], int)


def mean_action(policy, obs):
    """The policy's mean action (B, a) of observations ``obs`` (B, D), differentiable in its parameters."""
    latent = policy.mlp_extractor.forward_actor(policy.extract_features(obs, policy.pi_features_extractor))
    return policy.action_net(latent)


def batch_indices(n: int, batch: int, seed: int, step: int) -> np.ndarray:
    """The pair indices of gradient step ``step`` (0-based): batch ``step mod ceil(n / batch)`` of the permutation
    of epoch ``step // ceil(n / batch)``, seeded by ``(seed, epoch)``."""
    per = -(-n // batch)
    epoch, b = divmod(step, per)
    order = np.random.default_rng([seed, epoch]).permutation(n)
    return order[b * batch:(b + 1) * batch]


def train_regression(task: str, refs, source, out, steps: int, seed: int = 0, settings=None, snapshots=(),
                     progress: bool = True) -> Path:
    """One velocity-regression run (module docstring) of ``steps`` gradient steps on the reference file ``refs``
    into ``out`` (``source``: as :func:`environment`); returns the path of
    its ``model.zip``. A rerun on the same folder resumes from ``state.pt`` and gives the uninterrupted run's
    model; a folder of another configuration is refused (ValueError), as are an unknown task or empty data."""
    import torch
    from stable_baselines3 import PPO
    from tqdm import tqdm

    from ocp_snam.io import atomic_path, write_json
    from ocp_snam.settings import Settings, as_dict

    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    settings = settings or Settings()
    out = Path(out)
    config = dict(task=task, algo=ALGO, param="kin", regime="stagewise", refs=str(Path(refs).resolve()),
                  source=str(Path(source).resolve()), seed=seed, encoder="set", settings=json.loads(json.dumps(as_dict(settings), default=repr)))
    cpath = out / CONFIG
    if cpath.exists() and json.loads(cpath.read_text()) != config:
        raise ValueError(f"{out} holds a run of another configuration ({cpath}); use another --out")
    env = environment(task, settings, source)
    X, Y, scenes = pairs(refs, env, settings)
    tr, va = split(scenes, settings.learner.val_fraction, seed)
    out.mkdir(parents=True, exist_ok=True)
    write_json(cpath, config)
    torch.manual_seed(seed)
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, policy_kwargs=policy_kwargs("set", settings))
    policy = model.policy
    params = [p for name, p in policy.named_parameters()
              if not name.startswith(("value_net", "mlp_extractor.value_net", "vf_features_extractor", "log_std"))]
    opt = torch.optim.Adam(params, lr=settings.learner.lr)
    mpath, spath, ppath = out / MODEL, out / STATE, out / PROGRESS
    done = 0
    if spath.exists() and mpath.exists():
        state = torch.load(spath, weights_only=False)
        policy.load_state_dict(PPO.load(mpath, device="cpu").policy.state_dict())
        opt.load_state_dict(state["opt"])
        done = int(state["step"])
    rows = list(csv.DictReader(open(ppath))) if ppath.exists() else []
    rows = [r for r in rows if int(r["step"]) <= done]
    Xt, Yt = torch.from_numpy(X), torch.from_numpy(Y)
    rl = settings.rl

    def val_mse() -> float:
        if not len(va):
            return float("nan")
        with torch.no_grad():
            return float(((mean_action(policy, Xt[va]) - Yt[va]) ** 2).mean())

    def save(step: int) -> None:
        with atomic_path(mpath) as tmp:
            model.save(tmp.with_suffix(".zip"))
            tmp.with_suffix(".zip").replace(tmp)
        with atomic_path(spath) as tmp:
            torch.save({"opt": opt.state_dict(), "step": step}, tmp)
        with atomic_path(ppath) as tmp:
            with open(tmp, "w", newline="") as f:
                wr = csv.DictWriter(f, ["step", "train_mse", "val_mse", "wall_s"])
                wr.writeheader()
                wr.writerows(rows)

    pending = sorted(k for k in {int(k) for k in snapshots} if k <= steps and not snapshot_path(out, k).exists())

    def keep(step: int) -> None:
        while pending and step >= pending[0]:
            path = snapshot_path(out, pending.pop(0))
            path.parent.mkdir(exist_ok=True)
            with atomic_path(path) as tmp:
                model.save(tmp.with_suffix(".zip"))
                tmp.with_suffix(".zip").replace(tmp)

    every = max(1, settings.learner.val_every)
    wall0, t0 = float((rows[-1].get("wall_s") or 0.0) if rows else 0.0), time.perf_counter()
    bar = tqdm(total=steps, initial=min(done, steps), desc="velocity regression", disable=not progress)
    keep(done)
    policy.train()
    for step in range(done, steps):
        idx = tr[batch_indices(len(tr), rl.vreg_batch, seed, step)]
        loss = ((mean_action(policy, Xt[idx]) - Yt[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, settings.learner.clip)
        opt.step()
        k = step + 1
        if k % every == 0 or k == steps:
            rows.append({"step": k, "train_mse": float(loss.detach()), "val_mse": val_mse(),
                         "wall_s": wall0 + time.perf_counter() - t0})
            bar.set_postfix(val_mse=f"{rows[-1]['val_mse']:.4f}")
        if k % settings.learner.checkpoint_every == 0 or k == steps or (pending and k >= pending[0]):
            save(k)
            keep(k)
        bar.update(1)
    bar.close()
    if done >= steps:
        keep(steps)
    else:
        save(steps)
    plot_regression(out)
    return mpath


def plot_regression(out) -> None:
    """``curves.png``: the train and validation MSE of ``progress.csv`` against gradient steps."""
    from ocp_snam.plotting.style import pyplot, save

    path = Path(out) / PROGRESS
    rows = list(csv.DictReader(open(path))) if path.exists() else []
    if not rows:
        return
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.8, 3.2))
    k = [int(r["step"]) for r in rows]
    for key, label in (("train_mse", "train batch"), ("val_mse", "validation")):
        ax.plot(k, [float(r[key]) for r in rows], label=label)
    ax.set_xlabel("gradient steps")
    ax.set_ylabel("MSE of the Kin action")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    save(fig, Path(out) / "curves.png")


__all__ = ["ALGO", "SNAPSHOTS", "environment", "pairs", "split", "mean_action", "batch_indices", "train_regression",
           "plot_regression"]
