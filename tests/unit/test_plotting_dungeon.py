"""fig:dungeon_map's panels (ocp_snam.plotting.dungeon): the union of the sensing windows against brute force, and
a figure of a reference path with the sensed circles written as a PNG of the requested panels."""

import numpy as np
from PIL import Image

from ocp_snam.nav.sensing import PixelSensor
from ocp_snam.plotting.dungeon import plot_dungeon_paths, window_union
from ocp_snam.worlds.dungeon import dungeon_from_rgb, reference_path
from tests.unit.test_dungeon_map import synthetic


def test_window_union_is_the_pixels_whose_centre_some_window_holds():
    rng = np.random.default_rng(2)
    centres = rng.uniform(-5, 45, (7, 2))
    got = window_union((30, 40), centres, 6.5)
    rows, cols = np.indices((30, 40))
    px, py = cols + 0.5, rows + 0.5
    brute = np.zeros((30, 40), bool)
    for cx, cy in centres:
        brute |= (np.abs(px - cx) <= 6.5) & (np.abs(py - cy) <= 6.5)
    np.testing.assert_array_equal(got, brute)


def test_a_reference_path_figure_is_written(tmp_path):
    m = dungeon_from_rgb(synthetic())
    p = reference_path(m, 1.0)
    xy = p.cells[:, ::-1] + 0.5
    sensor = PixelSensor(m.free, 8.0, 1.0)
    rows = np.vstack([sensor.sense(c) for c in xy[::4]])
    out = tmp_path / "d.png"
    plot_dungeon_paths(m, {"grid A*": xy, "again": xy[::-1]}, out, 8.0, circles={"grid A*": rows},
                       sensed_at={"grid A*": xy[::4]})
    im = np.asarray(Image.open(out))
    assert im.ndim == 3 and im.shape[1] > im.shape[0]     # two panels side by side
    assert len(rows) > 0
