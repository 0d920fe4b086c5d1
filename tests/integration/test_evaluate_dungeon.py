"""``ocp-snam evaluate --task dungeon`` on two train maps and two methods: a row per map and method with the
navigate metrics, a summary with means and standard errors, fig:dungeon_map, a resumed run that reuses the
finished episodes' rows, and the refusals (nothing written)."""

import csv
import json
import shutil
from pathlib import Path

import pytest

from ocp_snam.cli import main

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dungeon_maps" / "train"


@pytest.fixture
def two_maps(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    for k in (1, 2):
        src = DATA / f"{k}.png"
        assert src.is_file(), f"dungeon maps missing: {src}"
        shutil.copy(src, maps / src.name)
    return maps


def test_rows_summary_figure_and_resume(tmp_path, two_maps, monkeypatch, capsys):
    out = tmp_path / "out"
    args = ["evaluate", "--task", "dungeon", "--maps", str(two_maps), "--out", str(out), "--workers", "1",
            "--methods", "astar-grid,pf"]
    assert main(args) == 0
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert [(r["map"], r["method"]) for r in rows] == [("1.png", "astar-grid"), ("2.png", "astar-grid"),
                                                      ("1.png", "pf"), ("2.png", "pf")]
    assert all(r["status"] == "goal" and float(r["spl"]) > 0.8 for r in rows)
    assert [float(r["mapping_ratio"]) == 1.0 for r in rows] == [True, True, False, False]
    summ = json.loads((out / "summary.json").read_text())
    assert set(summ) == {"astar-grid", "pf"}
    for method in summ:
        spl = [float(r["spl"]) for r in rows if r["method"] == method]
        assert summ[method]["episodes"] == 2 and summ[method]["success"]["mean"] == 1.0
        assert abs(summ[method]["spl"]["mean"] - sum(spl) / 2) < 1e-12
    assert (out / "dungeon_map.png").stat().st_size > 10_000 and (out / "summary.md").is_file()
    import numpy as np

    with np.load(out / "episodes" / "pf" / "1.npz") as z:
        assert z["q"].shape == (int(rows[2]["steps"]) + 1, 2) and z["circles"].shape[1] == 4
    # a resumed run runs no episode again: the rows it finds are what it reports
    import ocp_snam.evaluation.dungeon as ed

    monkeypatch.setattr(ed, "run_map", lambda *a: (_ for _ in ()).throw(AssertionError("ran again")))
    (out / "episodes.csv").unlink()
    assert main(args) == 0
    assert list(csv.DictReader(open(out / "episodes.csv"))) == rows
    capsys.readouterr()
    # other settings on the same --out are refused, nothing rerun or rewritten
    before = (out / "episodes.csv").read_bytes()
    assert main(args + ["--set", "dungeon.radius=1.5"]) == 2
    assert "was written with another configuration" in capsys.readouterr().err
    assert (out / "episodes.csv").read_bytes() == before


@pytest.mark.parametrize("extra, message", [
    (["--methods", "astar-grid,ppo"], "--methods: unknown on a dungeon map: ['ppo']"),
    (["--methods", "pf", "--split", "test-id"], "--split: applies to --task ring only"),
    (["--methods", "pf", "--figure-map", "7.png"], "--figure-map: '7.png' is not one of the maps"),
])
def test_bad_dungeon_evaluations_are_refused_with_nothing_written(tmp_path, two_maps, capsys, extra, message):
    out = tmp_path / "out"
    assert main(["evaluate", "--task", "dungeon", "--maps", str(two_maps), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {message}"), err
    assert not out.exists()


def test_ring_evaluate_still_needs_its_split(tmp_path, capsys):
    assert main(["evaluate", "--n", "1", "--methods", "pf", "--out", str(tmp_path / "o")]) == 2
    assert "error: --split: is required for --task ring" in capsys.readouterr().err
    assert main(["evaluate", "--split", "test-id", "--n", "1", "--methods", "pf", "--maps", "x",
                 "--out", str(tmp_path / "o")]) == 2
    assert "error: --maps: applies to --task dungeon only" in capsys.readouterr().err
