"""``ocp-snam evaluate``: the per-episode CSV, the aggregate table computed from it, resume, and bad input."""

import csv
import json

import numpy as np
import pytest

from ocp_snam.cli import main

OPTS = ["--split", "test-id", "--n", "1", "--pairs", "2", "--methods", "fixed,grl-snam", "--workers", "1"]
ARGS = ["evaluate"] + OPTS


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    assert main(ARGS + ["--out", str(out)]) == 0
    return out


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_every_method_meets_the_same_scenes_and_every_metric_is_a_column(run):
    rows = _rows(run / "episodes.csv")
    assert len(rows) == 4
    assert {r["method"] for r in rows} == {"fixed", "grl-snam"}
    by = {m: sorted(r["scene"] for r in rows if r["method"] == m) for m in ("fixed", "grl-snam")}
    assert by["fixed"] == by["grl-snam"] and len(set(by["fixed"])) == 2
    for col in ("spl", "min_clearance", "grazing", "compute_time_s", "mapping_ratio", "collisions", "detour"):
        assert col in rows[0]
    for r in rows:     # grazing is the threshold test on the episode's minimum clearance
        assert (r["grazing"] == "True") == (float(r["min_clearance"]) <= 0.05)
        assert float(r["compute_time_s"]) > 0
    assert all(float(r["mapping_ratio"]) == 1.0 for r in rows if r["method"] == "fixed")     # full map
    assert all(float(r["mapping_ratio"]) < 1.0 for r in rows if r["method"] == "grl-snam")   # windows only
    for f in ("summary.csv", "summary.md", "dashboard.png", "paths.png", "config.json"):
        assert (run / f).stat().st_size > 0
    # every table says which stage-exit protocol it used
    assert "stage exits: sensed map" in (run / "summary.md").read_text().splitlines()[0]
    assert json.loads((run / "config.json").read_text())["exits"] == "sensed"


def test_the_summary_is_the_mean_and_std_of_the_episode_rows(run):
    rows, summ = _rows(run / "episodes.csv"), _rows(run / "summary.csv")
    for m in ("fixed", "grl-snam"):
        mine = [r for r in rows if r["method"] == m]
        spl = np.array([float(r["spl"]) for r in mine])
        s_all = next(s for s in summ if s["method"] == m and s["subset"] == "all")
        assert int(s_all["n"]) == len(mine)
        assert float(s_all["spl_mean"]) == pytest.approx(spl.mean(), abs=1e-12)
        assert float(s_all["spl_std"]) == pytest.approx(spl.std(), abs=1e-12)
        succ = [r for r in mine if r["success"] == "True"]
        s_ok = next(s for s in summ if s["method"] == m and s["subset"] == "success")
        assert int(s_ok["n"]) == len(succ)
        if succ:
            assert float(s_ok["success_mean"]) == 1.0


def test_a_rerun_resumes_and_recomputes_only_missing_episodes(run, monkeypatch):
    import ocp_snam.evaluation.harness as ev

    victim = sorted((run / "episodes" / "fixed").glob("*.json"))[0]
    before = json.loads(victim.read_text())
    victim.unlink()
    calls = []
    real = ev.episode_task
    monkeypatch.setattr(ev, "episode_task", lambda *a: calls.append(a[0]) or real(*a))
    assert main(ARGS + ["--out", str(run)]) == 0
    assert calls == ["fixed"]
    after = json.loads(victim.read_text())
    assert {k: v for k, v in after.items() if k != "compute_time_s"} == \
        {k: v for k, v in before.items() if k != "compute_time_s"}          # seeded: the same episode again


@pytest.mark.parametrize("argv, field", [
    (["--methods", "fixed,nope"], "--methods"),
    (["--split", "nope"], "--split"),
    (["--n", "0"], "--n"),
    (["--pairs", "0"], "--pairs"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(argv, field, tmp_path, capsys):
    base = dict(zip(OPTS[0::2], OPTS[1::2]))
    base.update(dict(zip(argv[0::2], argv[1::2])))
    out = tmp_path / "out"
    assert main(["evaluate"] + [x for kv in base.items() for x in kv] + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {field}:")
    assert not out.exists()


def test_ray_executor_gives_the_same_rows(run, tmp_path):
    """The same episodes on a local Ray cluster (ocp_snam.parallel) give the same rows as one process."""
    pytest.importorskip("ray")
    from ocp_snam.evaluation.harness import evaluate
    from ocp_snam.settings import build

    rows = evaluate("test-id", 1, ["fixed", "grl-snam"], tmp_path, workers=2, executor="ray",
                    settings=build(overrides={"evaluation.pairs": 2}), progress=False, figures=False)
    ref = {(r["method"], r["scene"]): r for r in _rows(run / "episodes.csv")}
    assert len(rows) == len(ref) == 4
    for r in rows:
        old = ref[(r["method"], r["scene"])]
        for k in ("status", "spl", "path_length", "min_clearance", "steps"):
            assert str(r[k]) == old[k], k
