"""fig:online-correction-mechanism: the event-band merging and the figure on a small online run."""

from __future__ import annotations

import numpy as np
import pytest

from ocp_snam.settings import Settings
from ocp_snam.nav.analysis import active_alphas, event_bands, known_rows
from ocp_snam.plotting.online_correction import plot_online_correction
from ocp_snam.robots import robot_for
from tests.problems import open_scene


def test_event_bands_exact_including_both_ends():
    t = 0.5 * np.arange(10)                               # 0.0, 0.5, ..., 4.5 s
    ev = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1, 1], bool)    # runs 0-1, 4, 6-9 (the last step included)
    assert event_bands(t, ev) == [(0.0, 1.0), (2.0, 2.5), (3.0, 5.0)]


def test_event_bands_edge_cases():
    t = np.array([0.0, 0.1, 0.3, 0.6])                     # uneven steps: the last one repeats 0.3 s
    assert event_bands(t, np.zeros(4, bool)) == []
    assert event_bands(t, np.ones(4, bool)) == [(0.0, pytest.approx(0.9))]
    assert event_bands(t, [False, True, False, True]) == [(0.1, 0.3), (0.6, pytest.approx(0.9))]
    assert event_bands([2.0], [True]) == [(2.0, 2.0)]
    with pytest.raises(ValueError, match="differ in length"):
        event_bands(t, [True, False])


@pytest.fixture(scope="module")
def pair():
    from ocp_snam.nav.online import navigate

    scene = open_scene([(2.6, 2.15, 0.45), (3.9, 1.55, 0.35)], start=(0.8, 2.0), goal=(5.2, 2.0), radius=0.35)
    settings = Settings()
    model = robot_for(scene, settings)
    return scene, settings, model, navigate(scene, settings=settings, adapt=True), navigate(scene, settings=settings, adapt=False)


def test_active_alphas_match_the_recorded_weights(pair):
    _scene, settings, model, _ad, fr = pair
    amax, near = active_alphas(fr, model, settings.barrier.dhat, 2)
    assert amax.shape == (len(fr.t),) and near.shape == (len(fr.t), 2)
    seen = np.isfinite(amax)
    assert seen.any(), "the frozen run should pass within dhat of an obstacle"
    # frozen: every alpha is the fixed weight; the nearest active never exceeds the max
    np.testing.assert_allclose(amax[seen], settings.weights.alpha)
    assert np.all(near[seen, 0] <= amax[seen] + 1e-12)
    assert np.all(np.isnan(amax[~seen]) & np.isnan(near[~seen, 0]))


def test_active_alphas_skip_the_known_walls(pair):
    """Each alpha row starts with the wall discs; the nearest active obstacle's alpha must be read past them."""
    _scene, settings, model, ad, _fr = pair
    k0 = int(ad.extras["n_prior"])
    assert k0 > 0
    _amax, near = active_alphas(ad, model, settings.barrier.dhat, 1)
    obs = ad.extras["sensed"]
    checked = 0
    for n in range(0, len(ad.t), 7):
        a = np.asarray(ad.alpha[n])[k0:]
        if len(a) == 0:
            continue
        d = model.obstacle_clearances(ad.q[n], obs[: len(a)])
        if d.min() <= settings.barrier.dhat:
            assert near[n, 0] == a[int(np.argmin(d))]
            checked += 1
    assert checked > 0


def test_known_rows_pair_each_weight_with_its_obstacle(pair):
    """Row n's alpha belongs to the wall discs first, then to the sensed obstacles in discovery order: the
    obstacles known_rows returns line up with the whole row (the field zoom draws the force from them)."""
    from ocp_snam.nav.sensing import wall_discs

    scene, settings, _model, ad, _fr = pair
    k0 = int(ad.extras["n_prior"])
    sensed = np.asarray(ad.extras["sensed"], float)
    grew = set()
    for n in range(len(ad.t)):
        obs, a = known_rows(ad, n, scene.workspace, settings.sim.wall_bulge)
        assert len(obs) == len(a) == len(ad.alpha[n])
        np.testing.assert_array_equal(obs[:k0], wall_discs(scene.workspace, settings.sim.wall_bulge))
        np.testing.assert_array_equal(obs[k0:], sensed[: len(obs) - k0])
        grew.add(len(obs) - k0)
    assert len(grew) >= 2 and max(grew) == len(sensed)     # the sensed part grew during the run


def test_plot_online_correction_writes_png(pair, tmp_path):
    scene, settings, model, ad, fr = pair
    out = tmp_path / "fig" / "online-correction-mechanism.png"
    info = plot_online_correction(scene, ad, fr, model, out, title="unit", settings=settings)
    assert out.is_file()
    assert out.stat().st_size > 50_000                    # a full multi-panel figure, not a blank canvas
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == [out.name]   # the temporary file was renamed away
    ev = np.asarray(ad.extras["events"], bool)
    assert info["n_bands"] == int(np.sum(np.diff(np.r_[0, ev.astype(int)]) == 1))
    assert info["event_fraction"] == pytest.approx(ev.mean())
