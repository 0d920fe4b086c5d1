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


def test_a_resumed_runs_log_keeps_the_earlier_part(tmp_path):
    """stable-baselines3's CSV writer truncates progress.csv; the run's logger keeps the rows an earlier part wrote
    up to the checkpoint it resumes from (the later ones are repeated work), drops a partial last line, and
    appends the resumed part's rows under the same header (a new key widens every row)."""
    import csv

    from learners.rl.train import run_logger

    (tmp_path / "progress.csv").write_text("time/total_timesteps,time/time_elapsed\n2048,10\n4096,20\n6144,30\n81")
    log = run_logger(tmp_path, 4096)                 # the checkpoint was saved at 4 096 steps
    log.record("time/total_timesteps", 6144)
    log.record("time/time_elapsed", 7)
    log.record("train/n_updates", 30)
    log.dump(6144)
    log.close()
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert [(r["time/total_timesteps"], r["time/time_elapsed"]) for r in rows] == \
        [("2048", "10"), ("4096", "20"), ("6144", "7")]
    assert [r["train/n_updates"] for r in rows] == ["", "", "30"]
