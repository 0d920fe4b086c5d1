"""``references generate``: sample stage problems from scene files, solve, identify and certify them in parallel,
and store them (references.dataset).

The unit of work is a scene: its problems are sampled and solved by one worker, and its shard is written
atomically when it returns. Executors (ocp_snam.parallel): a process pool (``spawn``, the default; IPOPT is
never called from two threads of one process) or a Ray cluster (``executor="ray"``: a local one is started
unless ``RAY_ADDRESS`` points at one). Each scene's draws depend only on ``(seed, scene index)`` and every problem is solved cold from
its own guess, so the dataset is the same for any worker count and executor.
"""

from __future__ import annotations

import json
from pathlib import Path

from ocp_snam.parallel import WORKERS, check_executor, run_tasks
from ocp_snam.scene import Scene

from .dataset import (SCHEMA_VERSION, DatasetWriter, done_scenes, file_sha256, parts_dir, read_shard,
                      remove_partial, remove_stale_tmp, shard_path, versions, write_shard)
from .card import CARD_ATTR, card_json
from .problems import sample_scene, scene_files
from .solve import ReferenceConfig, solve_problem



def scene_task(path: str, scene_index: int, cfg: ReferenceConfig) -> list[dict]:
    """Sample and solve one scene's stage problems: its records (a scene without a path gives one failure)."""
    scene = Scene.load(path)
    probs, why = sample_scene(scene, Path(path).name, scene_index, cfg.per_scene, cfg.seed, cfg.N, cfg.T, cfg.C,
                              settings=cfg.settings)
    if why is not None:
        return [dict(id=f"{scene_index:05d}_xx", ok=False, scene=Path(path).name,
                     attrs=dict(reason=f"sampling: {why}", scene=Path(path).name), arrays={}, timing={})]
    return [solve_problem(p, cfg) for p in probs]


def _check_scene(path: Path, settings=None) -> str:
    """The robot kind of a scene file; InputError naming the file when the file or its robot is not valid
    (``robots.check_scene``: the robot fits at the start and the goal under ``settings``)."""
    from ocp_snam.errors import InputError
    from ocp_snam.robots import check_scene

    try:
        scene = Scene.load(path)
        check_scene(scene, settings)
    except InputError as exc:
        raise InputError(f"{path.name}: {exc.field}", exc.message) from None
    return scene.robot_kind


def _manifest(cfg: ReferenceConfig, files: list[Path], kinds) -> dict:
    return dict(schema_version=SCHEMA_VERSION, config_hash=cfg.hash(), config=json.dumps(cfg.to_dict(), sort_keys=True),
                scenes=json.dumps([[f.name, file_sha256(f)] for f in files]), **{CARD_ATTR: card_json(cfg, kinds)})


def generate(scenes_dir, out, cfg: ReferenceConfig | None = None, workers: int = WORKERS, executor: str = "process",
             resume: bool = False, progress: bool = True, on_scene=None) -> dict:
    """Build the dataset ``out`` (.h5) from the scene files of ``scenes_dir``; returns ``{n_problems, n_failed,
    n_scenes, solved_now}``. Raises FileExistsError when ``out`` exists, or when an unfinished run is there and
    ``resume`` is false; ValueError when ``resume`` meets shards of another configuration or scene set;
    ocp_snam.io.LockedError (an InputError, ``--out``) while another run builds ``out`` (lock :func:`lock_path`).
    ``on_scene(scene_index, records)`` is called in this process as each scene comes in."""
    cfg = cfg or ReferenceConfig.of()
    check_executor(executor, workers)
    files = scene_files(scenes_dir)
    # every scene and its robot are valid before anything is written
    kinds = sorted({_check_scene(f, cfg.settings) for f in files})
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; remove it or write elsewhere")
    from ocp_snam.io import exclusive_lock

    lock = lock_path(out)
    with exclusive_lock(lock, "--out", what=str(out)):
        try:
            return _generate(files, kinds, out, cfg, workers, executor, resume, progress, on_scene)
        finally:
            if out.exists():     # finished: every later run is refused by out.exists(), so the lock can go
                lock.unlink(missing_ok=True)


def lock_path(out) -> Path:
    """The lock beside the dataset ``out``, ``<out>.lock`` (ocp_snam.io.exclusive_lock): held while a run builds
    ``out``, removed once ``out`` exists; a failed or killed run leaves it, empty and unlocked, for the resume."""
    return Path(str(out) + ".lock")


def _generate(files, kinds, out: Path, cfg, workers, executor, resume, progress, on_scene) -> dict:
    from tqdm import tqdm

    if out.exists():            # again under the lock: a run that just ended may have written it
        raise FileExistsError(f"{out} exists; remove it or write elsewhere")
    man = _manifest(cfg, files, kinds)
    mpath = parts_dir(out) / "manifest.json"
    if parts_dir(out).is_dir():
        if not resume:
            raise FileExistsError(f"an unfinished run is in {parts_dir(out)}; pass --resume to finish it")
        old = json.loads(mpath.read_text()) if mpath.exists() else None
        if old != man:
            raise ValueError(f"--resume: {parts_dir(out)} was written for another configuration or scene set")
        remove_stale_tmp(out)
    else:
        remove_partial(out)
        from ocp_snam.io import write_json

        write_json(mpath, man)
    done = done_scenes(out)
    todo = [i for i in range(len(files)) if i not in done]
    bar = tqdm(total=len(files), initial=len(done), unit="scene", disable=not progress, desc="references")
    writer = DatasetWriter(out, dict(man, versions=json.dumps(versions(), sort_keys=True)))
    for i in sorted(done):
        writer.add(read_shard(shard_path(out, i)))
    counts = dict(ok=writer.n_ok, failed=writer.n_failed)

    def record(i: int, recs: list[dict]) -> None:
        write_shard(out, i, recs)
        writer.add(recs)
        counts["ok"] += sum(r["ok"] for r in recs)
        counts["failed"] += sum(not r["ok"] for r in recs)
        bar.set_postfix(counts)
        bar.update(1)
        if on_scene is not None:
            on_scene(i, recs)

    try:
        run_tasks(scene_task, {i: (str(files[i]), i, cfg) for i in todo}, workers, executor, record)
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
    summary = writer.commit()
    return dict(summary, n_scenes=len(files), solved_now=len(todo))
