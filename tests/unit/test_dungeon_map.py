"""Dungeon maps (ocp_snam.worlds.dungeon): the greyscale rule of the data README, the markers, the signed distance
field against brute force, and clear errors on bad files."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image
from scipy import ndimage

from ocp_snam.errors import InputError
from ocp_snam.geometry.gridmap import sample_field, signed_distance
from ocp_snam.worlds.dungeon import dungeon_files, dungeon_from_rgb, gray_levels, load_dungeon

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dungeon_maps"
WALL, FREE, YELLOW, RED = (127, 127, 127), (195, 195, 195), (255, 217, 0), (238, 22, 31)


def maps(split: str, n: int) -> list[Path]:
    folder = DATA / split
    if not folder.is_dir():
        pytest.fail(f"dungeon maps missing: expected {folder} (the data lives in ../shared/data/dungeon_maps)")
    return dungeon_files(folder)[:n]


def synthetic() -> np.ndarray:
    """A 48 x 64 map: walls on the border and one inner block, a start block at rows 8-15 / columns 8-15 and a
    target block at rows 32-39 / columns 48-55 with a one-pixel antialiased rim above it."""
    img = np.empty((48, 64, 3), np.uint8)
    img[:] = WALL
    img[4:44, 4:60] = FREE
    img[16:32, 24:40] = WALL
    img[8:16, 8:16] = YELLOW
    img[31, 47:57] = (200, 120, 120)         # an antialiased rim on one side: gray 137, an obstacle by the rule
    img[32:40, 48:56] = RED
    return img


def test_the_greyscale_rule_and_the_markers_on_a_synthetic_map():
    img = synthetic()
    g = gray_levels(img)
    assert {int(v) for v in np.unique(g)} == {127, 195, 209, 68, 137}
    m = dungeon_from_rgb(img)
    expect = (g > 150) | ((g >= 60) & (g <= 80))
    np.testing.assert_array_equal(m.free, expect)
    assert m.free[8:16, 8:16].all() and m.free[32:40, 48:56].all() and not m.free[31, 47]
    np.testing.assert_allclose(m.start, [12.0, 12.0])      # the block's pixel centres average to its centre
    np.testing.assert_allclose(m.target, [52.0, 36.0])


def test_the_signed_distance_is_the_brute_force_distance_between_pixel_centres():
    m = dungeon_from_rgb(synthetic())
    rows, cols = np.indices(m.free.shape)
    centres = np.c_[cols.ravel() + 0.5, rows.ravel() + 0.5]
    wall, free = centres[~m.free.ravel()], centres[m.free.ravel()]
    d_wall = np.sqrt(((centres[:, None, :] - wall[None]) ** 2).sum(-1)).min(1)
    d_free = np.sqrt(((centres[:, None, :] - free[None]) ** 2).sum(-1)).min(1)
    brute = np.where(m.free.ravel(), d_wall, -d_free).reshape(m.free.shape)
    np.testing.assert_allclose(m.sdf, brute, atol=1e-12)
    np.testing.assert_allclose(signed_distance(m.free, 0.25), 0.25 * brute, atol=1e-12)
    # bilinear between centres: exact at centres, the mean of the four at a shared corner
    np.testing.assert_allclose(m.distance(centres[:50]), brute.ravel()[:50], atol=1e-12)
    assert m.distance([[10.0, 10.0]])[0] == pytest.approx(m.sdf[9:11, 9:11].mean())
    assert sample_field(m.sdf, m.grid, [[-5.0, -5.0]])[0] == m.sdf[0, 0]


def test_real_maps_follow_the_data_readme():
    """On train maps: the border is occupied, the layout is constant on 16 x 16 blocks away from the markers, the
    free space is one 8-connected region holding both markers, and the start and target lie in free space."""
    for f in maps("train", 5):
        m = load_dungeon(f)
        assert m.shape == (480, 640)
        assert not (m.free[0].any() or m.free[-1].any() or m.free[:, 0].any() or m.free[:, -1].any())
        rgb = np.asarray(Image.open(f).convert("RGB"))
        g = gray_levels(rgb)
        layout = np.where(g == 127, 0, 1)            # walls against everything else (free and markers)
        blocks = layout.reshape(30, 16, 40, 16)
        assert (blocks == blocks[:, :1, :, :1]).all(), f
        lab, n = ndimage.label(m.free, structure=np.ones((3, 3)))
        big = np.bincount(lab.ravel())[1:].argmax() + 1
        for p in (m.start, m.target):
            c, r = int(p[0]), int(p[1])
            assert m.free[r, c] and lab[r, c] == big and m.sdf[r, c] > 1.0, f
        assert m.distance([m.start])[0] > 4.0        # the marker blocks are 16 px: their centres are clear


def test_bad_files_are_input_errors_naming_the_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_dungeon(tmp_path / "none.png")
    junk = tmp_path / "junk.png"
    junk.write_text("not an image")
    with pytest.raises(InputError, match="junk.png: not a readable image"):
        load_dungeon(junk)
    img = synthetic()
    img[8:16, 8:16] = FREE
    Image.fromarray(img).save(tmp_path / "nostart.png")
    with pytest.raises(InputError, match="nostart.png: no start"):
        load_dungeon(tmp_path / "nostart.png")
    with pytest.raises(InputError, match="no .png dungeon maps"):
        dungeon_files(tmp_path / "empty")
    files = [tmp_path / f"{k}.png" for k in (10, 2, 1)]
    for f in files:
        Image.fromarray(synthetic()).save(f)
    assert [f.name for f in dungeon_files(tmp_path)][:3] == ["1.png", "2.png", "10.png"]


def _dijkstra_length(m, radius: float) -> float:
    """The shortest octile length (px) from the start's pixel to the target's by scipy's Dijkstra on the move graph
    (ocp_snam.geometry.astar.move_graph, built from the mask without A*'s on-the-fly moves)."""
    from scipy.sparse.csgraph import dijkstra

    from ocp_snam.geometry.astar import move_graph

    mask = m.clear(radius)
    W = mask.shape[1]
    (sr, sc), (tr, tc) = m.cell_of(m.start), m.cell_of(m.target)
    return float(dijkstra(move_graph(mask), indices=sr * W + sc)[tr * W + tc])


def _check_reference_path(f, radius: float) -> None:
    from ocp_snam.worlds.dungeon import reference_path

    m = load_dungeon(f)
    p = reference_path(m, radius)
    ref = _dijkstra_length(m, radius)
    assert p.length == pytest.approx(ref, rel=1e-12), f
    mask = m.clear(radius)
    assert mask[tuple(p.cells.T)].all()                       # the path keeps the radius off every wall square
    steps = np.abs(np.diff(p.cells, axis=0))
    assert (steps.max(axis=1) == 1).all()                     # 8-connected moves
    assert p.length == pytest.approx(np.hypot(*steps.T).sum(), rel=1e-12)


def test_grid_astar_agrees_with_dijkstra_on_real_maps():
    from ocp_snam.settings import Settings

    radius = Settings().dungeon.radius
    for f in maps("train", 3):
        _check_reference_path(f, radius)


def test_a_blocked_marker_or_target_is_an_input_error():
    from ocp_snam.worlds.dungeon import reference_path

    m = dungeon_from_rgb(synthetic(), "syn.png")
    assert reference_path(m, 1.0).length > 0
    with pytest.raises(InputError, match="syn.png: the start pixel .* within 9.0 px of a wall"):
        reference_path(m, 9.0)
    img = synthetic()
    img[4:44, 44] = WALL                                     # a wall from top to bottom cuts the target off
    with pytest.raises(InputError, match="not reachable"):
        reference_path(dungeon_from_rgb(img, "cut.png"), 1.0)


@pytest.mark.slow
def test_grid_astar_agrees_with_dijkstra_on_all_200_test_maps():
    from ocp_snam.settings import Settings

    files = maps("test", 200)
    assert len(files) == 200
    for f in files:
        _check_reference_path(f, Settings().dungeon.radius)


def test_the_agent_moves_by_explicit_euler_in_the_open_and_clips_its_command():
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.dungeon import advance, command

    s = Settings().dungeon
    m = dungeon_from_rgb(synthetic())
    x0 = np.array([12.0, 24.0])
    x1, contact = advance(m, x0, [1.0, -2.0], s)
    assert not contact
    np.testing.assert_allclose(x1, x0 + s.tau * np.array([1.0, -2.0]), atol=1e-12)
    np.testing.assert_allclose(command([10.0, 0.0], s), [s.action_max, 0.0])           # the box
    v = command([2.0, -10.0], s)                           # the box gives (2, -3), then the speed limit scales it
    assert np.hypot(*v) == pytest.approx(s.v_max) and v[0] / v[1] == pytest.approx(2.0 / -s.action_max)


def test_the_agent_stops_at_the_last_sub_step_off_the_wall():
    """Driven straight at the inner wall block (columns 24-39), the agent stops short of it: never in contact,
    within one sub-step of contact, and it reports the refused sub-step."""
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.dungeon import advance, clearance

    s = Settings().dungeon
    m = dungeon_from_rgb(synthetic())
    x = np.array([14.0, 24.0])
    hits = 0
    for _ in range(40):
        x, contact = advance(m, x, [3.0, 0.0], s)
        hits += contact
        assert clearance(m, x[None], s.radius)[0] >= 0.0
    assert hits > 0
    assert 24.0 - s.radius - s.v_max * s.tau / s.substeps <= x[0] <= 24.0 - s.radius


@given(x=st.floats(5.0, 58.0), y=st.floats(5.0, 42.0), ax=st.floats(-5.0, 5.0), ay=st.floats(-5.0, 5.0),
       n=st.integers(1, 30))
@settings(max_examples=60, deadline=None)
def test_the_agent_never_ends_on_a_wall(x, y, ax, ay, n):
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.dungeon import advance, clearance

    s = Settings().dungeon
    m = _SYNTHETIC
    p = np.array([x, y])
    if clearance(m, p[None], s.radius)[0] < 0.0:
        return                                           # starts on a wall: not a state the agent can be in
    for _ in range(n):
        p, _ = advance(m, p, [ax, ay], s)
        assert clearance(m, p[None], s.radius)[0] >= 0.0


_SYNTHETIC = dungeon_from_rgb(synthetic())


def test_string_pulling_keeps_the_disc_clear_and_shortens_the_grid_path():
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.dungeon import pulled_path, reference_length, reference_path, segment_clear

    r = Settings().dungeon.radius
    for f in maps("train", 3):
        m = load_dungeon(f)
        grid = reference_path(m, r)
        pts = pulled_path(m, grid.cells, r)
        np.testing.assert_array_equal(pts[0], m.start)
        np.testing.assert_array_equal(pts[-1], m.target)
        assert all(segment_clear(m, a, b, r) for a, b in zip(pts[:-1], pts[1:]))
        L = reference_length(m, r)
        assert np.hypot(*(m.target - m.start)) <= L < grid.length
    m = dungeon_from_rgb(synthetic())
    assert segment_clear(m, [10.0, 24.0], [20.0, 24.0], 1.0)          # in the open
    assert not segment_clear(m, [10.0, 24.0], [50.0, 24.0], 1.0)      # through the inner wall block
    assert segment_clear(m, [10.0, 24.0], [22.5, 24.0], 1.0)          # the disc ends 0.5 px short of it
    assert not segment_clear(m, [10.0, 24.0], [23.2, 24.0], 1.0)      # the disc ends 0.2 px inside it


def test_grid_astar_follows_its_path_to_the_target_without_contact():
    from ocp_snam.baselines.dungeon import follow_path
    from ocp_snam.evaluation.metrics import dungeon_metrics
    from ocp_snam.settings import Settings

    st = Settings()
    for f in maps("train", 3):
        m = load_dungeon(f)
        ep, info = follow_path(m, st)
        met = dungeon_metrics(ep, m, st, full_map=True)
        assert ep.status == "goal" and met["collisions"] == 0 and met["min_clearance"] > 0, f
        assert 0.9 < met["spl"] <= 1.0 and met["mapping_ratio"] == 1.0
        assert np.hypot(*(ep.q[-1] - m.target)) < st.dungeon.eps_goal
        steps = np.hypot(*np.diff(ep.q, axis=0).T)
        assert steps.max() <= st.dungeon.v_max * st.dungeon.tau + 1e-9     # the speed limit holds


@pytest.mark.parametrize("name", ["pf", "cbf", "dwa"])
def test_the_local_controllers_reach_the_target_through_the_window(name):
    """PF, CBF and DWA on train map 1 through the dungeon's window sensor and stage manager: the target, no
    contact, a mapping ratio below 1 (the map is sensed, not read), and only circles the sensor returned."""
    from ocp_snam.baselines.dungeon import run_local
    from ocp_snam.evaluation.metrics import dungeon_metrics
    from ocp_snam.settings import Settings

    st = Settings()
    m = load_dungeon(maps("train", 1)[0])
    ep, info = run_local(m, st, name)
    met = dungeon_metrics(ep, m, st, full_map=False)
    assert ep.status == "goal" and met["collisions"] == 0 and met["min_clearance"] > 0
    assert 0.0 < met["mapping_ratio"] < 0.2 and met["spl"] > 0.9
    assert len(info["circles"]) > 0 and len(info["sensed_at"]) > 0
    assert np.hypot(*np.diff(ep.q, axis=0).T).max() <= st.dungeon.v_max * st.dungeon.tau + 1e-9
