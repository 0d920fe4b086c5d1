"""``ocp-snam rl train`` on a tiny budget: a SAC run on two generated ring train scenes writes its model, its
stable-baselines3 CSV log and its curves, resumes to a larger budget in the same folder, and a folder of another
configuration is refused with nothing written."""

import json

import pytest

pytest.importorskip("stable_baselines3", reason="the [rl] extra (bash .ci/setup installs it)")

from ocp_snam.cli import main  # noqa: E402


def test_rl_train_writes_resumes_and_refuses(tmp_path, capsys):
    scenes = tmp_path / "scenes"
    assert main(["scenes", "generate", "--split", "train", "--n", "2", "--seed", "0", "--out", str(scenes)]) == 0
    out = tmp_path / "sac"
    args = ["rl", "train", "--task", "ring", "--algo", "sac", "--param", "kin", "--regime", "full",
            "--scenes", str(scenes), "--checkpoint-every", "40", "--out", str(out), "--set", "sim.n_max=60"]
    assert main(args + ["--steps", "120"]) == 0
    assert {"model.zip", "replay_buffer.pkl", "progress.csv", "run.json"} <= {p.name for p in out.iterdir()}
    from stable_baselines3 import SAC

    assert SAC.load(out / "model.zip").num_timesteps == 120
    assert main(args + ["--steps", "200"]) == 0             # resumes: 80 more
    model = SAC.load(out / "model.zip")
    model.load_replay_buffer(out / "replay_buffer.pkl")
    assert model.num_timesteps == 200 and model.replay_buffer.size() == 200    # the first 120 were kept
    assert json.loads((out / "run.json").read_text())["algo"] == "sac"
    capsys.readouterr()
    before = sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir())
    assert main(args[:5] + ["ppo"] + args[6:] + ["--steps", "10"]) == 2
    assert "another configuration" in capsys.readouterr().err
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir()) == before
