"""Slow smoke test of issue 18: every algorithm x parameterisation trains on a tiny budget on the ring's stagewise
regime, keeps a snapshot, and its policy is evaluated through the harness on held-out scenes with finite
metrics; PPO, SAC and TRPO do the same on the dungeon (both regimes, kin)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("sb3_contrib", reason="the [rl] extra (bash .ci/setup installs it)")

from ocp_snam.cli import main  # noqa: E402

pytestmark = pytest.mark.slow
MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dungeon_maps"


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    out = tmp_path_factory.mktemp("rl_smoke") / "scenes"
    assert main(["scenes", "generate", "--split", "train", "--n", "3", "--seed", "1", "--out", str(out)]) == 0
    return out


def _finite_rows(path: Path, method: str, n: int) -> list[dict]:
    import csv

    rows = list(csv.DictReader(open(path)))
    assert len(rows) == n and all(r["method"] == method for r in rows)
    for r in rows:
        assert r["status"] in ("goal", "collision", "timeout", "stuck", "out_of_bounds")
        assert math.isfinite(float(r["path_length"])) and math.isfinite(float(r["min_clearance"]))
        assert int(r["steps"]) >= 1
    return rows


@pytest.mark.parametrize("algo", ["ppo", "sac", "trpo"])
@pytest.mark.parametrize("param", ["kin", "dyn", "coef"])
def test_every_algorithm_and_parameterisation_trains_and_evaluates_on_the_ring(tmp_path, scenes, algo, param):
    out = tmp_path / "run"
    steps = 300 if algo == "sac" else 2048           # one PPO/TRPO rollout; SAC past its 100 warm-up steps
    assert main(["rl", "train", "--task", "ring", "--algo", algo, "--param", param, "--scenes", str(scenes),
                 "--steps", str(steps), "--snapshots", "150", "--out", str(out)]) == 0
    progress = (out / "progress.csv").read_text().splitlines()
    assert len(progress) >= 2 and (out / "snapshots" / "model_150.zip").is_file()
    assert json.loads((out / "run.json").read_text())["param"] == param
    ev = tmp_path / "eval"
    assert main(["evaluate", "--split", "test-id", "--n", "1", "--pairs", "2", "--methods", f"{algo}-{param}",
                 "--checkpoint", str(out), "--workers", "1", "--out", str(ev), "--set", "sim.n_max=300"]) == 0
    _finite_rows(ev / "episodes.csv", f"{algo}-{param}", 2)


@pytest.mark.parametrize("algo", ["ppo", "sac", "trpo"])
@pytest.mark.parametrize("regime", ["stagewise", "full"])
def test_every_algorithm_trains_and_evaluates_on_the_dungeon(tmp_path, algo, regime):
    out = tmp_path / "run"
    steps = 150 if algo == "sac" else 2048
    assert main(["rl", "train", "--task", "dungeon", "--algo", algo, "--param", "kin", "--regime", regime,
                 "--maps", str(MAPS / "train"), "--steps", str(steps), "--out", str(out),
                 "--set", "dungeon.n_max=100"]) == 0
    ev = tmp_path / "eval"
    assert main(["evaluate", "--task", "dungeon", "--maps", str(MAPS / "test" / "1.png"), "--methods",
                 f"{algo}-kin", "--checkpoint", str(out), "--workers", "1", "--out", str(ev),
                 "--set", "dungeon.n_max=200"]) == 0
    _finite_rows(ev / "episodes.csv", f"{algo}-kin", 1)
