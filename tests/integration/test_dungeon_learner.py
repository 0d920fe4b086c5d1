"""The dungeon's learning pipeline end to end on a tiny budget: stage scenes cut from two train maps, their
references, a navigator trained on them, and GRL-SNAM on a train map driven by that checkpoint."""

from pathlib import Path

import numpy as np

from ocp_snam.cli import main

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dungeon_maps" / "train"


def test_scenes_references_train_and_navigate_on_a_dungeon_map(tmp_path):
    import json
    import shutil

    maps = tmp_path / "maps"
    maps.mkdir()
    for k in (1, 2):
        assert (DATA / f"{k}.png").is_file(), f"dungeon maps missing: {DATA}"
        shutil.copy(DATA / f"{k}.png", maps / f"{k}.png")
    assert main(["scenes", "dungeon", "--maps", str(maps), "--per-map", "3", "--out", str(tmp_path / "st")]) == 0
    assert len(list((tmp_path / "st").glob("*.json"))) == 6
    refs = tmp_path / "refs.h5"
    assert main(["references", "generate", "--scenes", str(tmp_path / "st"), "--out", str(refs), "--workers", "1",
                 "--set", "references.C=32"]) == 0
    assert main(["train", "--refs", str(refs), "--out", str(tmp_path / "nav"), "--steps", "10", "--seed", "0"]) == 0
    out = tmp_path / "run"
    assert main(["navigate", str(DATA / "1.png"), "--method", "grl-snam", "--checkpoint", str(tmp_path / "nav"),
                 "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "grl-snam" and m["collisions"] == 0 and m["steps"] > 0
    from ocp_snam.settings import Settings

    fixed = Settings().weights
    with np.load(out / "trajectory.npz") as z:   # the first step's weights are the navigator's proposal
        assert np.all(np.isfinite(z["beta"])) and z["beta"][0] > 0 and z["beta"][0] != fixed.beta
        assert z["mu"][0] != Settings().dungeon.mu
