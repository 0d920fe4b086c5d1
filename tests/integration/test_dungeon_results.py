"""paper/dungeon_results.py on two train maps and two methods: a row per map and method with the navigate metrics,
a summary with means and standard errors, and a resumed run that reuses the finished episodes' rows."""

import csv
import json
import shutil
from pathlib import Path

import pytest

from paper.dungeon_results import main

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dungeon_maps" / "train"


def test_rows_summary_and_resume(tmp_path, monkeypatch):
    maps = tmp_path / "maps"
    maps.mkdir()
    for k in (1, 2):
        src = DATA / f"{k}.png"
        assert src.is_file(), f"dungeon maps missing: {src}"
        shutil.copy(src, maps / src.name)
    out = tmp_path / "out"
    args = ["--maps", str(maps), "--out", str(out), "--workers", "1", "--methods", "astar-grid,pf"]
    assert main(args) == 0
    rows = list(csv.DictReader(open(out / "rows.csv")))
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
    # a resumed run solves nothing again: the rows it finds are what it reports
    import paper.dungeon_results as dr

    monkeypatch.setattr(dr, "run_map", lambda path, method: (_ for _ in ()).throw(AssertionError("ran again")))
    (out / "rows.csv").unlink()
    assert main(args) == 0
    assert list(csv.DictReader(open(out / "rows.csv"))) == rows
    with pytest.raises(SystemExit, match="unknown methods"):
        main(args[:-1] + ["astar-grid,ppo"])
