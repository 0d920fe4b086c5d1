"""Dungeon stage scenes (ocp_snam.worlds.dungeon_stages) and their references: the scenes are the sensing
windows along a train map's waypoint path, and the stage OCP solved on the window's circles keeps the agent off
the map's true walls."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ocp_snam.settings import Settings, replace
from ocp_snam.worlds.dungeon import exact_clearance, load_dungeon, segment_clear

from tests.unit.test_dungeon_map import maps


def test_stage_scenes_are_windows_on_the_path_in_metres():
    from ocp_snam.geometry.circles import fit_circles
    from ocp_snam.worlds.dungeon_stages import stage_scenes

    st = Settings()
    d = st.dungeon
    k = d.px_per_m
    m = load_dungeon(maps("train", 1)[0])
    scenes = stage_scenes(m, 0, 5, 3, st)
    assert len(scenes) == 5 and [s.meta["stage_index"] for s in scenes] == list(range(5))
    for sc in scenes:
        c = np.array(sc.meta["window_centre_px"])
        ws = sc.workspace
        lo, hi = np.array([ws.xmin, ws.ymin]) * k, np.array([ws.xmax, ws.ymax]) * k
        np.testing.assert_allclose(lo, np.maximum(c - d.window_half, 0.0), atol=1e-9)
        for p in (sc.start, sc.goal):
            px = np.asarray(p) * k
            assert np.all(px > lo) and np.all(px < hi)
            assert exact_clearance(m, px, d.radius) >= d.d_wp - 1e-9      # on the waypoint path
        circles = fit_circles(m.free, (*lo, *hi), d.circle_slack).rows()
        np.testing.assert_allclose(sc.obstacles[:, :3] * k, circles[:, :3], rtol=1e-12)
        assert sc.robot_kind == "point" and sc.robot_radius * k == d.radius
    again = stage_scenes(m, 0, 5, 3, st)
    assert all(np.array_equal(a.obstacles, b.obstacles) and np.array_equal(a.start, b.start)
               for a, b in zip(scenes, again))                          # seeded by (seed, map index)
    assert not np.array_equal(stage_scenes(m, 1, 1, 3, st)[0].start, scenes[0].start)


def test_stage_references_keep_the_agent_off_the_true_walls(tmp_path):
    """Every certified hard solution of the stage OCP on a window's circles, mapped back to px, keeps the agent's
    disc off the map's wall squares at every knot and along every segment between knots (to the OCP's tunnelling
    tolerance): the circles stand for the walls, and C = 32 keeps every circle of these windows."""
    import h5py

    from references.generate import generate
    from references.solve import ReferenceConfig
    from ocp_snam.worlds.dungeon_stages import stage_scenes

    st = replace(Settings(), {"references.C": 32, "references.per_scene": 2})
    d = st.dungeon
    k = d.px_per_m
    scenes = {}
    (tmp_path / "scenes").mkdir()
    for i, f in enumerate(maps("train", 2)):
        m = load_dungeon(f)
        for sc in stage_scenes(m, i, 3, 0, st):
            assert len(sc.obstacles) <= st.references.C
            name = f"dungeon_{f.stem}_stage{sc.meta['stage_index']:02d}.json"
            sc.save(tmp_path / "scenes" / name)
            scenes[name] = m
    out = tmp_path / "refs.h5"
    res = generate(tmp_path / "scenes", out, ReferenceConfig.of(st), workers=1, progress=False)
    assert res["n_problems"] >= 10 and res["n_failed"] == 0
    tol = st.references.tunnel_tol * k
    with h5py.File(out, "r") as f:
        for pid, g in f["problems"].items():
            m = scenes[g.attrs["scene"]]
            x = g["hard"]["x"][()] * k
            assert min(exact_clearance(m, p, d.radius) for p in x) >= -tol, pid
            assert all(segment_clear(m, a, b, d.radius - tol) for a, b in zip(x[:-1], x[1:])), pid
            assert json.loads(g.attrs["tunnelling"]) == []
