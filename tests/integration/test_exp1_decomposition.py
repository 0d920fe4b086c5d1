"""paper/exp1_decomposition.py: the split of the exp1 excess length into route rule, exploration and controller, and
the mapping effort of exploration, recomputed here from the episodes it reads and from the kinematic point."""

import csv
import json

import numpy as np
import pytest

from ocp_snam.evaluation.harness import evaluate, scene_id
from ocp_snam.evaluation.metrics import reference_lengths
from ocp_snam.nav.analysis import kinematic_episode
from ocp_snam.robots import robot_for
from ocp_snam.settings import build
from ocp_snam.worlds.procedural import generate_scenes
from paper.exp1_decomposition import KINEMATIC, main

N, PAIRS = 1, 2


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """grl-snam and cbf on N x PAIRS test-id and test-ood scenes, under sensed and full-map exits."""
    root = tmp_path_factory.mktemp("exp1")
    for arm, sets in (("sensed", {}), ("full-map", {"stages.exits": "full-map"})):
        s = build(overrides={"evaluation.pairs": PAIRS, **sets})
        for split in ("test-id", "test-ood"):
            evaluate(split, N, ["grl-snam", "cbf"], root / arm / split, workers=1, settings=s, progress=False,
                     figures=False)
    return root


def test_the_decomposition_is_what_its_episodes_and_the_kinematic_point_give(runs, tmp_path):
    out = tmp_path / "decomposition.md"
    assert main(["--runs", str(runs), "--n", str(N), "--pairs", str(PAIRS), "--workers", "1", "--out", str(out)]) == 0
    got = json.loads(out.with_suffix(".json").read_text())
    text = out.read_text()
    assert "## test-id" in text and "## test-ood" in text and "Mapping effort" in text
    for split in ("test-id", "test-ood"):
        scenes = generate_scenes(split, N * PAIRS, 0, pairs_per_env=PAIRS)
        # the kinematic rows, recomputed
        for name, sets in KINEMATIC.items():
            s = build(overrides=list(sets))
            rows = []
            for sc in scenes:
                k = kinematic_episode(sc, s)
                L_ref, _ = reference_lengths(sc, robot_for(sc, s))
                assert k["reached"]
                rows.append(k["path_length"] - L_ref)
            assert got[split][f"kinematic, {name}"]["excess_m"] == pytest.approx(np.mean(rows), rel=1e-12)
        # the ring rows: the mean of path_length - L_ref over the successful episodes of the csv
        for arm in ("sensed", "full-map"):
            with open(runs / arm / split / "episodes.csv") as fh:
                rows = [r for r in csv.DictReader(fh) if r["method"] == "grl-snam" and r["success"] == "True"]
            assert {r["scene"] for r in rows} <= {scene_id(sc) for sc in scenes}
            ex = np.mean([float(r["path_length"]) - float(r["L_ref"]) for r in rows])
            assert got[split][f"ring, {arm}"]["excess_m"] == pytest.approx(ex, rel=1e-12)
        assert "ring, widest" not in got[split]             # not run: left out, not invented
        # the mapping ratio of each method under both protocols is in the table
        with open(runs / "sensed" / split / "episodes.csv") as fh:
            cbf = [float(r["mapping_ratio"]) for r in csv.DictReader(fh) if r["method"] == "cbf"]
        assert f"{np.mean(cbf):.3f}" in text
