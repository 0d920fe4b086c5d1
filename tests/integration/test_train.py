"""``ocp-snam train`` (learners/train.py) on a tiny generated reference set: the outputs, the split by scene, an
interrupted run resumed to the uninterrupted run's loss curve exactly, and refusals of bad input."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from learners.data import read_windows, split_by_scene  # noqa: E402
from learners.train import CHECKPOINT, read_metrics, train  # noqa: E402
from ocp_snam.cli import main  # noqa: E402
from ocp_snam.settings import build  # noqa: E402
from references.generate import generate  # noqa: E402
from references.solve import ReferenceConfig  # noqa: E402
from tests.problems import train_scene_dir  # noqa: E402

TINY = ["learner.H=2", "learner.batch=2", "learner.multi_starts=1", "learner.val_every=2", "learner.checkpoint_every=1"]


@pytest.fixture(scope="module")
def refs(tmp_path_factory):
    scenes = train_scene_dir(tmp_path_factory.mktemp("scenes"), 3)
    out = tmp_path_factory.mktemp("refs") / "refs.h5"
    s = generate(scenes, out, ReferenceConfig.of(build(overrides={"references.N": 30, "references.per_scene": 2})),
                 workers=1, progress=False)
    assert s["n_problems"] >= 4
    return out


def test_windows_follow_the_references_and_the_split_keeps_scenes_apart(refs):
    s = build(overrides=TINY)
    W = read_windows(refs, 2, s, stride=3)
    assert len(W) >= 4 * 5
    for w in W:
        # the OCP's discretisation: x_{k+1} = x_k + h u_k
        assert abs(w.q_ref[1:] - w.q_ref[:-1] - w.h * w.v_ref).max() < 1e-9
        assert (w.obstacles[:, 2] > 0).all() and len(w.tokens) == 1 + len(w.active)
    tr, va = split_by_scene(W, 0.34, 0)
    assert tr and va and not {w.scene for w in tr} & {w.scene for w in va}


def test_train_writes_its_outputs_and_a_resumed_run_repeats_the_uninterrupted_curve(refs, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["train", "--refs", str(refs), "--out", str(a), "--steps", "4", "--seed", "3",
                 *sum((["--set", o] for o in TINY), [])]) == 0
    for name in (CHECKPOINT, "metrics.csv", "curves.png", "config.json"):
        assert (a / name).is_file()
    rows = read_metrics(a / "metrics.csv")
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert all(math.isfinite(r["loss"]) and r["loss"] > 0 for r in rows)
    assert [r["step"] for r in rows if math.isfinite(r["val_loss"])] == [2, 4]
    s = build(overrides=[*TINY, "learner.steps=4"])
    train(refs, b, s, seed=3, progress=False, stop_after=2)          # interrupted after step 2
    assert [r["step"] for r in read_metrics(b / "metrics.csv")] == [1, 2]
    train(refs, b, s, seed=3, progress=False)                          # resumed
    assert read_metrics(b / "metrics.csv") == rows                     # bit for bit
    sa, sb = torch.load(a / CHECKPOINT, weights_only=False), torch.load(b / CHECKPOINT, weights_only=False)
    assert all(torch.equal(sa["model"][k], sb["model"][k]) for k in sa["model"])
    # another seed is another run: refused in the same folder, nothing written
    before = (b / "metrics.csv").read_bytes()
    assert main(["train", "--refs", str(refs), "--out", str(b), "--steps", "4", "--seed", "4",
                 *sum((["--set", o] for o in TINY), [])]) == 2
    assert (b / "metrics.csv").read_bytes() == before


def test_train_refuses_a_missing_reference_file(tmp_path):
    assert main(["train", "--refs", str(tmp_path / "none.h5"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()
