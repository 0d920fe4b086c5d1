"""The trained RL policies as harness methods (learners.rl.evaluate): ``navigate`` and ``evaluate --method
ppo-kin ... --checkpoint RUN_DIR`` on ring scenes and dungeon maps, the episode against a replay of the policy's
actions in its environment, and the refusals of a missing, mismatched or absent model."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the [rl] extra (bash .ci/setup installs it)")

from ocp_snam.cli import main  # noqa: E402

MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dungeon_maps"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A ring run (SAC, kin, stagewise) and a dungeon run (SAC, coef, full) of 64 steps each, and ring scenes."""
    root = tmp_path_factory.mktemp("rl_eval")
    scenes = root / "scenes"
    assert main(["scenes", "generate", "--split", "train", "--n", "2", "--seed", "0", "--out", str(scenes)]) == 0
    ring, dungeon = root / "ring", root / "dungeon"
    assert main(["rl", "train", "--task", "ring", "--algo", "sac", "--param", "kin", "--regime", "stagewise",
                 "--scenes", str(scenes), "--steps", "64", "--out", str(ring)]) == 0
    assert main(["rl", "train", "--task", "dungeon", "--algo", "sac", "--param", "coef", "--regime", "full",
                 "--maps", str(MAPS / "train"), "--steps", "64", "--out", str(dungeon),
                 "--set", "dungeon.n_max=40"]) == 0
    return root, scenes, ring, dungeon


def test_a_ring_episode_is_the_policy_replayed_in_its_environment(runs):
    """The harness's runner drives the ring from the scene's start with the policy's deterministic actions in the
    environment it was trained in (goal: the stage exit, as trained stagewise); a replay of the same actions
    through a fresh environment gives the same states, and the recorded port forces are those actions'."""
    from learners.rl.evaluate import load
    from learners.rl.ring_env import RingEnv
    from ocp_snam.evaluation.methods import runner
    from ocp_snam.robots import robot_for
    from ocp_snam.scene import Scene
    from ocp_snam.settings import Settings, replace

    _, scenes, ring, _ = runs
    sc = Scene.load(sorted(scenes.glob("train_*.json"))[0])
    st = replace(Settings(), {"rl.checkpoint": str(ring), "sim.n_max": 40})
    ep = runner("sac-kin")(sc, st, None)
    np.testing.assert_array_equal(ep.q[0], robot_for(sc, st).rest_state(sc.start))
    assert 1 <= ep.steps <= 40 and ep.status in ("goal", "collision", "timeout", "stuck", "out_of_bounds")
    model, cfg = load(ring)
    env = RingEnv(scenes=[sc], regime="full", param="kin", settings=st, goal="exit")
    env.reset(seed=0)
    assert env.aim == "exit" and cfg["regime"] == "stagewise"
    obs = env.observation()
    for n in range(ep.steps):
        a, _ = model.predict(obs, deterministic=True)
        np.testing.assert_array_equal(ep.u_f[n], env.weights(a).u_f)
        obs, *_ = env.step(a)
        np.testing.assert_array_equal(ep.q[n + 1], env.q)
    again = runner("sac-kin")(sc, st, None)
    np.testing.assert_array_equal(again.q, ep.q)


def test_navigate_and_evaluate_run_a_policy_and_refuse_a_wrong_model(runs, capsys):
    root, scenes, ring, dungeon = runs
    scene = str(sorted(scenes.glob("train_*.json"))[0])
    out = root / "nav"
    assert main(["navigate", scene, "--method", "sac-kin", "--checkpoint", str(ring / "model.zip"), "--out",
                 str(out), "--set", "sim.n_max=30"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "sac-kin" and 1 <= m["steps"] <= 30 and math.isfinite(m["path_length"])
    ev = root / "ev"
    assert main(["evaluate", "--split", "test-id", "--n", "1", "--pairs", "2", "--methods", "sac-kin",
                 "--checkpoint", str(ring), "--workers", "1", "--out", str(ev), "--set", "sim.n_max=30"]) == 0
    rows = (ev / "episodes.csv").read_text().splitlines()
    assert len(rows) == 3 and all(r.startswith("sac-kin,") for r in rows[1:])
    capsys.readouterr()
    for args, why in ((["--method", "ppo-kin", "--checkpoint", str(ring)], "holds sac-kin"),
                      (["--method", "sac-kin"], "needs its trained model"),
                      (["--method", "sac-kin", "--checkpoint", str(root / "nowhere")], "cannot read"),
                      (["--method", "sac-coef", "--checkpoint", str(dungeon)], "dungeon task")):
        assert main(["navigate", scene, *args, "--out", str(root / "bad")]) == 2
        assert why in capsys.readouterr().err
        assert not (root / "bad").exists()


def test_a_policy_runs_on_a_dungeon_map(runs):
    """``evaluate --task dungeon`` with the dungeon run: its row has the dungeon metrics, from the map's start."""
    root, _, _, dungeon = runs
    out = root / "evd"
    assert main(["evaluate", "--task", "dungeon", "--maps", str(MAPS / "test" / "1.png"), "--methods", "sac-coef",
                 "--checkpoint", str(dungeon), "--workers", "1", "--out", str(out), "--set", "dungeon.n_max=30"]) == 0
    text = (out / "episodes.csv").read_text().splitlines()
    assert len(text) == 2 and "sac-coef" in text[1]
