"""Training the deep-RL baselines with stable-baselines3 and sb3-contrib (issue 18; docs/rl.md):
``ocp-snam rl train --task ring|dungeon --algo ppo|sac|trpo --param kin|dyn|coef``.

One run is one algorithm x parameterisation x regime x seed on one task's train split, in ``out``:

* vectorised environments (``--envs`` of them; in subprocesses when more than one), each seeded ``seed + i``;
* stable-baselines3's own logger writing ``progress.csv``; ``curves.png`` (the mean episode return and length
  against environment steps) drawn from it;
* ``model.zip`` (and, for SAC, ``replay_buffer.pkl``) saved every ``--checkpoint-every`` environment steps and at
  the end, atomically; ``run.json`` the run's configuration; with ``--snapshots``, copies of the model at those
  step counts in ``snapshots/`` (the learning curves' points). A rerun on the same folder loads the model and its
  replay buffer and continues to ``--steps`` (stable-baselines3 does not keep the generators' states, so a
  resumed run is not the uninterrupted one draw for draw); a folder of another configuration is refused.
"""

from __future__ import annotations

import json
from pathlib import Path

ALGOS = {"ppo": ("stable_baselines3", "PPO"), "sac": ("stable_baselines3", "SAC"), "trpo": ("sb3_contrib", "TRPO")}
TASKS = ("ring", "dungeon")
ENCODERS = ("set", "mlp")
MODEL, BUFFER, CONFIG, SNAPSHOTS = "model.zip", "replay_buffer.pkl", "run.json", "snapshots"


def algorithm(name: str):
    """The stable-baselines3 (or sb3-contrib) class of ``name``."""
    from importlib import import_module

    mod, cls = ALGOS[name]
    return getattr(import_module(mod), cls)


def env_factory(task: str, source: str, regime: str, param: str, settings, seed: int):
    """A picklable constructor of one seeded, Monitor-wrapped environment (for the vectorised environments)."""

    def make():
        from stable_baselines3.common.monitor import Monitor

        if task == "ring":
            from learners.rl.ring_env import RingEnv

            env = RingEnv(scenes=source, regime=regime, param=param, settings=settings)
        else:
            from learners.rl.dungeon_env import DungeonEnv

            env = DungeonEnv(maps=source, regime=regime, param=param, settings=settings)
        env.reset(seed=seed)
        return Monitor(env)

    return make


def snapshot_path(out, steps: int) -> Path:
    """Where a run in ``out`` keeps its model as it was after ``steps`` environment steps."""
    return Path(out) / SNAPSHOTS / f"model_{int(steps)}.zip"


def policy_kwargs(encoder: str, settings) -> dict:
    """stable-baselines3's ``policy_kwargs`` of ``encoder``: ``set``, the learner's set encoder over the observation's
    slots (:class:`learners.rl.encoder.SetFeatures`, sized by ``settings.learner``); ``mlp``, the library's
    flattening of the observation."""
    if encoder == "mlp":
        return {}
    from learners.rl.encoder import SetFeatures

    return dict(features_extractor_class=SetFeatures,
                features_extractor_kwargs=dict(k=settings.rl.slots, settings=settings.learner))


def train_rl(task: str, algo: str, param: str, regime: str, source: str, out, steps: int, seed: int = 0,
             n_envs: int = 1, checkpoint_every: int = 10_000, settings=None, progress: bool = True,
             snapshots=(), encoder: str = "set") -> Path:
    """One run (module docstring); returns the path of ``model.zip``. ``snapshots``: environment step counts at
    which a copy of the model is kept (:func:`snapshot_path`, for the learning curves), the first time the run
    passes each. ``encoder``: ``set`` (the learner's set encoder, the default, as the paper trains its RL
    baselines) or ``mlp`` (:func:`policy_kwargs`). ValueError for an unknown name, or for an ``out`` that holds a
    run of another configuration."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from ocp_snam.io import atomic_path, write_json
    from ocp_snam.settings import Settings, as_dict

    if task not in TASKS or algo not in ALGOS or encoder not in ENCODERS:
        raise ValueError(f"task must be one of {TASKS}, algo one of {tuple(ALGOS)} and encoder one of {ENCODERS}, "
                         f"got {task!r}, {algo!r}, {encoder!r}")
    settings = settings or Settings()
    out = Path(out)
    config = dict(task=task, algo=algo, param=param, regime=regime, source=str(Path(source).resolve()), seed=seed,
                  n_envs=n_envs, encoder=encoder, settings=json.loads(json.dumps(as_dict(settings), default=repr)))
    cpath = out / CONFIG
    if cpath.exists() and json.loads(cpath.read_text()) != config:
        raise ValueError(f"{out} holds a run of another configuration ({cpath}); use another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_json(cpath, config)
    fns = [env_factory(task, source, regime, param, settings, seed + i) for i in range(n_envs)]
    vec = SubprocVecEnv(fns, start_method="spawn") if n_envs > 1 else DummyVecEnv(fns)
    cls = algorithm(algo)
    mpath = out / MODEL
    if mpath.exists():
        model = cls.load(mpath, env=vec, device="cpu")
        if algo == "sac" and (out / BUFFER).exists():
            model.load_replay_buffer(out / BUFFER)
    else:
        model = cls("MlpPolicy", vec, seed=seed, device="cpu", verbose=0,
                    policy_kwargs=policy_kwargs(encoder, settings))
    model.set_logger(run_logger(out, model.num_timesteps))

    def save() -> None:
        with atomic_path(mpath) as tmp:
            model.save(tmp.with_suffix(".zip"))
            tmp.with_suffix(".zip").replace(tmp)
        if algo == "sac":
            with atomic_path(out / BUFFER) as tmp:
                model.save_replay_buffer(tmp.with_suffix(".pkl"))
                tmp.with_suffix(".pkl").replace(tmp)

    pending = sorted(k for k in set(int(k) for k in snapshots) if not snapshot_path(out, k).exists())

    def keep() -> None:
        while pending and model.num_timesteps >= pending[0]:
            path = snapshot_path(out, pending.pop(0))
            path.parent.mkdir(exist_ok=True)
            with atomic_path(path) as tmp:
                model.save(tmp.with_suffix(".zip"))
                tmp.with_suffix(".zip").replace(tmp)

    class Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.num_timesteps % checkpoint_every < self.training_env.num_envs:
                save()
            keep()
            return True

    left = steps - model.num_timesteps
    try:
        if left > 0:
            model.learn(total_timesteps=left, callback=Checkpoint(), reset_num_timesteps=False,
                        progress_bar=progress and _has_rich())
        save()
        keep()
    finally:
        vec.close()
    plot_curves(out)
    return mpath


def _has_rich() -> bool:
    """stable-baselines3's progress bar needs ``rich`` besides tqdm."""
    from importlib.util import find_spec

    return find_spec("rich") is not None


def run_logger(out: Path, done: int):
    """stable-baselines3's CSV logger on ``out/progress.csv``, keeping the rows an earlier part of the run wrote up
    to ``done`` environment steps (the checkpoint it resumes from; later rows were work the resume repeats).
    Its CSV writer truncates the file it opens, so a resumed run lost its log before the resume (the runs
    resumed before 2026-12-25 have logs from their last resume on). A partial last line (a killed write) is
    dropped."""
    from stable_baselines3.common.logger import CSVOutputFormat, Logger

    path = Path(out) / "progress.csv"
    old = path.read_text() if path.is_file() else ""

    class KeepingCSV(CSVOutputFormat):
        def __init__(self, filename: str):
            super().__init__(filename)
            lines = old.split("\n")[:-1]          # the complete lines only
            if len(lines) > 1:
                self.keys = lines[0].split(self.separator)
                col = self.keys.index("time/total_timesteps") if "time/total_timesteps" in self.keys else None
                kept = [ln for ln in lines[1:] if col is None or _steps(ln.split(self.separator)[col]) <= done]
                self.file.write("\n".join([lines[0], *kept]) + "\n")
                self.file.flush()

    return Logger(str(out), [KeepingCSV(str(path))])


def _steps(cell: str) -> float:
    """An environment-step count of a CSV cell (0 when empty: such a row is kept)."""
    return float(cell) if cell else 0.0


def plot_curves(out) -> None:
    """``curves.png``: the mean episode return and length of ``progress.csv`` against environment steps."""
    import csv

    from ocp_snam.plotting.style import pyplot, save

    path = Path(out) / "progress.csv"
    if not path.exists():
        return
    rows = [r for r in csv.DictReader(open(path)) if r.get("rollout/ep_rew_mean")]
    if not rows:
        return
    t = [float(r["time/total_timesteps"]) for r in rows]
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for ax, key, label in ((axes[0], "rollout/ep_rew_mean", "mean episode return"),
                           (axes[1], "rollout/ep_len_mean", "mean episode length (steps)")):
        ax.plot(t, [float(r[key]) for r in rows])
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
    fig.tight_layout()
    save(fig, Path(out) / "curves.png")
