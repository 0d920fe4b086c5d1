"""Procedural ring scenes (ocp_snam.worlds.procedural): determinism, certification, split statistics, structures,
JSON round trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ocp_snam.geometry.astar import shortest_path
from ocp_snam.geometry.gridmap import HALF_DIAG
from ocp_snam.scene import Scene
from ocp_snam.settings import GeneratorSettings, Settings
from ocp_snam.worlds.procedural import (LAYOUTS, SPLITS, bottleneck_clearance, generate_environment, generate_scenes,
                                        obstacle_density, sample_pairs, split_settings)

SEEDS = range(10)
S_MIN = Settings().ring.s_min     # the ring's minimum scale: the certified radius is s_min r


def _js(scene: Scene) -> str:
    return json.dumps(scene.to_dict(), sort_keys=True)


@pytest.fixture(scope="module")
def scenes() -> dict[str, list[Scene]]:
    """20 train, 10 test-id and 20 test-ood scenes: seeds 0..9 with 2, 1 and 2 scenes each."""
    per_seed = {"train": 2, "test-id": 1, "test-ood": 2}
    return {split: [sc for seed in SEEDS for sc in generate_scenes(split, per_seed[split], seed)] for split in SPLITS}


@pytest.fixture(scope="module")
def stats(scenes) -> dict[str, dict[str, np.ndarray]]:
    """Per-split arrays computed from the scenes themselves (not from the generator's bookkeeping alone)."""
    out = {}
    for split, sc in scenes.items():
        out[split] = {
            "gap_ratio": np.array([np.mean([g["ratio"] for g in s.meta["gaps"]]) for s in sc]),
            "gap_width": np.array([np.mean([g["width"] for g in s.meta["gaps"]]) for s in sc]),
            "density": np.array([obstacle_density(s, s.meta["grid_h"]) for s in sc]),
            "bottleneck": np.array([bottleneck_clearance(s, s.meta["grid_h"]) for s in sc]),
            "rigid_infeasible": np.array([not s.meta["rigid_feasible"] for s in sc]),
        }
    return out


def test_split_settings():
    assert split_settings("train") == split_settings("test-id") == GeneratorSettings()
    ood, train = split_settings("test-ood"), split_settings("train")
    assert ood.gap_ratio_range[1] < train.gap_ratio_range[1] and ood.gap_ratio_range[1] <= 1.0
    assert ood.clutter_density[0] > train.clutter_density[1]
    with pytest.raises(ValueError):
        split_settings("validation")
    with pytest.raises(ValueError):
        generate_scenes("val", 1, 0)
    with pytest.raises(ValueError):
        generate_environment("train", -1)


def test_determinism_and_streams(scenes):
    again = generate_scenes("train", 2, 3)
    assert [_js(s) for s in again] == [_js(s) for s in scenes["train"][6:8]]
    # A shorter call is a prefix of a longer one (environment i depends only on (split, seed, i)).
    assert _js(generate_scenes("test-ood", 1, 5)[0]) == _js(scenes["test-ood"][10])
    # Same seed, different split (train vs test-id share statistics): different scenes.
    tid = scenes["test-id"][3]
    tr = scenes["train"][6]
    assert tid.seed == tr.seed == 3
    assert not np.array_equal(tid.obstacles, tr.obstacles)
    assert tid.robot_radius != tr.robot_radius
    # Different seeds, same split: different environments.
    assert not np.array_equal(scenes["train"][0].obstacles, scenes["train"][2].obstacles)


def test_environments_in_worker_processes_give_the_same_scenes():
    """generate_scenes(workers=2) runs each environment in a spawn worker: the same scenes, in the same order, also
    when the last environment contributes only some of its pairs."""
    one = generate_scenes("test-id", 5, 4, pairs_per_env=2)
    two = generate_scenes("test-id", 5, 4, pairs_per_env=2, workers=2)
    assert [_js(s) for s in two] == [_js(s) for s in one]
    assert [(s.meta["env_index"], s.meta["pair_index"]) for s in two] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0)]


def test_every_scene_certified(scenes):
    for split, sc in scenes.items():
        s = split_settings(split)
        for scene in sc:
            r, m, ws = scene.robot_radius, scene.meta, scene.workspace
            assert scene.split == split and scene.robot_kind == "ring"
            assert 0.30 <= r <= 0.50
            assert (ws.xmin, ws.xmax, ws.ymin, ws.ymax) == (0.0, 8.0, 0.0, 8.0)
            assert m["certified_radius"] == pytest.approx(S_MIN * r, abs=1e-15)
            path = shortest_path(scene, S_MIN * r, s.grid_h, "conservative")
            assert path is not None, (split, m["env_index"])
            assert path.length == pytest.approx(m["L_ref"], abs=1e-12)
            assert path.length >= np.linalg.norm(scene.goal - scene.start) - 1e-9
            for p in (scene.start, scene.goal):
                clr = min(float(scene.point_clearance(p)), float(ws.boundary_distance(p)))
                assert clr >= r + s.start_margin - 1e-12
            # Start on one side, goal on the other (bands of width 0.2 L).
            band = s.start_band * s.L
            left, right = (scene.start, scene.goal) if m["start_side"] == "left" else (scene.goal, scene.start)
            assert left[0] <= band + s.grid_h and right[0] >= s.L - band - s.grid_h
            # The grid's widest-path value must admit the certified radius (8-connected moves without corner
            # cutting connect exactly when 4-connected chains do).
            b = bottleneck_clearance(scene, s.grid_h)
            assert b >= S_MIN * r + s.grid_h * HALF_DIAG
            # rigid_feasible is the liberal test, i.e. the widest path admits r - h sqrt(2)/2.
            assert m["rigid_feasible"] == (b >= r - s.grid_h * HALF_DIAG)
            assert (m["L_rigid"] is None) == (not m["rigid_feasible"] or
                                              shortest_path(scene, r, s.grid_h, "conservative") is None)


def test_rigid_infeasible_share(scenes, stats):
    frac = {split: float(stats[split]["rigid_infeasible"].mean()) for split in SPLITS}
    print(f"rigid-infeasible share: {frac}")
    assert frac["test-ood"] >= 0.30
    assert frac["test-ood"] > frac["train"]
    # Spot-check the flag with the planner itself: a rigid disc of the rest radius finds no liberal path.
    bad = [s for s in scenes["test-ood"] if not s.meta["rigid_feasible"]][:4]
    assert len(bad) == 4
    for s in bad:
        assert shortest_path(s, s.robot_radius, s.meta["grid_h"], "liberal") is None
        assert s.meta["L_rigid"] is None


def test_structures_and_gaps(scenes):
    tags = set()
    for scene in scenes["train"]:
        tags |= set(scene.meta["structures"])
    assert set(LAYOUTS) <= tags
    for split, sc in scenes.items():
        s = split_settings(split)
        for scene in sc:
            m, r = scene.meta, scene.robot_radius
            assert m["layout"] in m["structures"]
            n_walls = len(m["gaps"])  # one gap per wall
            if m["layout"] == "zigzag":
                assert 2 <= n_walls <= 3
                ys = [g["y"] for g in m["gaps"]]
                sides = [y > s.L / 2 for y in ys]
                assert all(a != b for a, b in zip(sides, sides[1:])), ys  # gaps alternate sides
            else:
                assert n_walls == 1
            if m["layout"] == "cul-de-sac":
                assert 1 <= len(m["pockets"]) <= 2
                for pk in m["pockets"]:
                    # The pocket opens towards the start: its mouth is nearer the start side than its back.
                    if m["start_side"] == "left":
                        assert pk["x_mouth"] < pk["x_back"]
                    else:
                        assert pk["x_mouth"] > pk["x_back"]
                    assert pk["width"] >= 1.3 * 2 * r - 1e-9
            for g in m["gaps"]:
                assert g["width"] >= 2 * S_MIN * r + 0.12
                assert g["ratio"] == pytest.approx(g["width"] / (2 * r), abs=1e-12)
                # Gap width is between circle surfaces: the gap centre is exactly g/2 from the nearest surface.
                c = float(scene.point_clearance(np.array([g["x"], g["y"]])))
                assert c == pytest.approx(g["width"] / 2, abs=1e-9)
            # Walls are sealed: every route crosses every wall through its gap, so the widest path cannot be
            # wider than the narrowest gap (plus the grid's offset from the gap's mid-line, < 0.01 m).
            b = bottleneck_clearance(scene, s.grid_h)
            assert b <= min(g["width"] for g in m["gaps"]) / 2 + 0.01


def test_ood_shift(stats):
    tr, ood = stats["train"], stats["test-ood"]
    print(f"mean gap ratio train {tr['gap_ratio'].mean():.3f} ood {ood['gap_ratio'].mean():.3f}; "
          f"density train {tr['density'].mean():.3f} ood {ood['density'].mean():.3f}")
    assert ood["gap_ratio"].mean() < tr["gap_ratio"].mean() - 0.1
    assert ood["gap_width"].mean() < tr["gap_width"].mean()
    assert np.mean(ood["gap_ratio"] < 1.0) >= 0.8  # "mostly below 2r"
    assert ood["density"].mean() > tr["density"].mean() + 0.02
    # The passage the route must take is narrower too (widest-path clearance, m).
    assert ood["bottleneck"].mean() < tr["bottleneck"].mean()
    # test-id matches train: its mean gap ratio lies inside the train range.
    assert split_settings("train").gap_ratio_range[0] < stats["test-id"]["gap_ratio"].mean() < 1.5


def test_pairs_per_env_and_sample_pairs():
    two = generate_scenes("train", 3, 11, pairs_per_env=2)
    assert [s.meta["env_index"] for s in two] == [0, 0, 1]
    assert [s.meta["pair_index"] for s in two] == [0, 1, 0]
    assert np.array_equal(two[0].obstacles, two[1].obstacles)
    assert not np.allclose(two[0].start, two[1].start)
    env = generate_environment("test-ood", 4)
    got = sample_pairs(env, 3, np.random.default_rng(0))
    assert len(got) == 3
    for s in got:
        assert shortest_path(s, s.meta["certified_radius"], s.meta["grid_h"], "conservative") is not None
        assert s.robot_radius == env.robot_radius and np.array_equal(s.obstacles, env.obstacles)


def test_the_papers_fifty_pairs_per_environment_can_be_drawn():
    """evaluation.pairs is 50 (the paper's protocol): the draws scale with the pairs asked for, where the fixed
    max_pair_tries (40) could never give 50; the first pairs are those of a smaller request."""
    got = generate_scenes("test-id", 50, 0, pairs_per_env=50)
    assert len(got) == 50 and {s.meta["env_index"] for s in got} == {0}
    assert [s.meta["pair_index"] for s in got] == list(range(50))
    few = generate_scenes("test-id", 5, 0, pairs_per_env=5)
    assert all(np.array_equal(a.start, b.start) and np.array_equal(a.goal, b.goal) for a, b in zip(few, got))


def test_json_round_trip(scenes, tmp_path):
    for i, scene in enumerate(scenes["test-ood"][:5] + scenes["train"][:5]):
        path = tmp_path / f"scene_{i}.json"
        scene.save(path)
        back = Scene.load(path)
        assert _js(back) == _js(scene)
        assert np.array_equal(back.obstacles, scene.obstacles)
        assert np.array_equal(back.start, scene.start) and np.array_equal(back.goal, scene.goal)
        assert back.meta == scene.meta and back.robot_radius == scene.robot_radius
        assert math.isclose(shortest_path(back, back.meta["certified_radius"], back.meta["grid_h"]).length, scene.meta["L_ref"],
                            abs_tol=1e-12)
