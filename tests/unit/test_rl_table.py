"""paper/rl_table.py reads run folders as paper/rl_runs.sh writes them: the training cost summed over resumed parts
(stable-baselines3 restarts its clock at each learn call), the velocity regression's gradient steps, the learning
curve's first snapshot past the issue's threshold, and the completeness of the held-out evaluations."""

import csv

from paper.rl_table import collect, reached, training, wall_cell

FIELDS = ["method", "success", "spl", "path_length", "min_clearance", "collisions"]


def _episodes(path, rows):
    path.mkdir(parents=True)
    with open(path / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        w.writerows(dict(zip(FIELDS, r)) for r in rows)


def test_wall_time_sums_the_resumed_parts(tmp_path):
    run = tmp_path / "ring" / "stagewise" / "ppo-kin" / "seed0"
    run.mkdir(parents=True)
    # two parts: 0-20 s, then a resumed part whose clock restarts at 5 s and ends at 15 s
    (run / "progress.csv").write_text("time/total_timesteps,time/time_elapsed,train/n_updates\n"
                                      "2048,10,\n4096,20,10\n6144,5,20\n8192,15,30\n")
    assert training(run) == {"steps": 8192.0, "wall_s": 35.0, "updates": 30.0, "logged_from": 2048.0}
    assert wall_cell(training(run)) == "0.6"


def test_a_log_without_its_first_part_gives_a_lower_bound(tmp_path):
    """A run resumed before its log was kept across resumes: its log starts at the last resume, so the wall time is
    that part's, marked as a lower bound with the step the log starts at."""
    run = tmp_path / "ring" / "stagewise" / "ppo-kin" / "seed1"
    run.mkdir(parents=True)
    (run / "progress.csv").write_text("time/total_timesteps,time/time_elapsed,train/n_updates\n"
                                      "702048,12,3400\n1001472,1200,4880\n")
    r = training(run)
    assert r["logged_from"] == 702048.0 and r["wall_s"] == 1200.0
    assert wall_cell(r) == "≥ 20.0 (log from 702,048 steps)"


def test_regression_counts_gradient_steps(tmp_path):
    run = tmp_path / "ring" / "stagewise" / "vreg-kin" / "seed1"
    run.mkdir(parents=True)
    (run / "progress.csv").write_text("step,train_mse,val_mse,wall_s\n100,0.1,0.2,3.5\n200,0.05,0.1,7.25\n")
    assert training(run) == {"steps": 0.0, "wall_s": 7.25, "updates": 200.0, "logged_from": 0.0}


def test_curve_threshold_and_completeness(tmp_path):
    run = tmp_path / "ring" / "stagewise" / "sac-coef" / "seed2"
    run.mkdir(parents=True)
    # success 1/2 at 100 steps; success 1 with SPL 0.6, then 0.75 (the first to pass both thresholds)
    _episodes(run / "val" / "100", [("sac-coef", "True", 0.9, 5, 0.1, 0), ("sac-coef", "False", 0.0, 9, 0.1, 1)])
    _episodes(run / "val" / "300", [("sac-coef", "True", 0.6, 5, 0.1, 0)] * 2)
    _episodes(run / "val" / "1000", [("sac-coef", "True", 0.7, 5, 0.1, 0), ("sac-coef", "True", 0.8, 5, 0.1, 0)])
    _episodes(run / "eval" / "test-id", [("sac-coef", "True", 0.7, 5, 0.1, 0)] * 100)
    (rec,) = collect(tmp_path)
    assert [p[0] for p in rec["curve"]] == [100, 300, 1000]
    assert rec["curve"][0][2] == 0.5 and abs(rec["curve"][2][4] - 0.75) < 1e-12
    assert reached(rec["curve"]) == rec["to_threshold"] == 1000.0
    assert not rec["done"]                      # test-ood is missing
    _episodes(run / "eval" / "test-ood", [("sac-coef", "False", 0.0, 5, 0.1, 1)] * 100)
    assert collect(tmp_path)[0]["done"]


def test_dungeon_runs_sit_beside_grl_snam_on_the_test_maps(tmp_path):
    from paper.rl_table import grl_rows, markdown

    run = tmp_path / "runs" / "dungeon" / "stagewise" / "vreg-kin" / "seed0"
    run.mkdir(parents=True)
    (run / "progress.csv").write_text("step,train_mse,val_mse,wall_s\n100,0.1,0.2,3.5\n")
    _episodes(run / "eval" / "test", [("vreg-kin", "False", 0.0, 5, 1.0, 1)] * 200)
    _episodes(tmp_path / "dungeon", [("grl-snam", "True", 0.9, 5, 4.0, 0), ("pf", "True", 0.8, 5, 3.0, 0)] * 200)
    grl = grl_rows(tmp_path / "exp1", tmp_path / "dungeon")
    assert len(grl["test"]) == 200 and not grl["test-id"]
    md = markdown(collect(tmp_path / "runs"), grl, None)
    table = md.split("## dungeon: held-out results per run")[1].split("## dungeon: learning curves")[0]
    rows = [line for line in table.splitlines() if line.startswith("| ")][1:]
    assert rows[0].startswith("| vreg-kin | stagewise | 0 |") and "0.000 ± 0.000" in rows[0]
    assert rows[1].startswith("| grl-snam (fixed weights, paper/results/dungeon) |") and "1.000 ± 0.000" in rows[1]
