"""The velocity regression (learners.rl.regression, the paper's within-framework variant): its pairs are the
environment's observation of each reference knot and the Kin action of the knot's velocity; a resumed run gives
the uninterrupted run's model; the harness runs it as ``vreg-kin``; bad input is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the [rl] extra (bash .ci/setup installs it)")
torch = pytest.importorskip("torch")

from ocp_snam.cli import main  # noqa: E402
from ocp_snam.settings import Settings, build  # noqa: E402
from references.generate import generate  # noqa: E402
from references.solve import ReferenceConfig  # noqa: E402
from tests.problems import train_scene_dir  # noqa: E402

N = 30


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    scenes = train_scene_dir(tmp_path_factory.mktemp("scenes"), 3)
    refs = tmp_path_factory.mktemp("refs") / "refs.h5"
    s = generate(scenes, refs, ReferenceConfig.of(build(overrides={"references.N": N, "references.per_scene": 2})),
                 workers=1, progress=False)
    assert s["n_problems"] >= 4
    return scenes, refs, s["n_problems"]


def test_the_pairs_are_the_observation_of_each_knot_and_the_kin_action_of_its_velocity(data):
    import h5py

    from learners.rl.regression import environment, pairs, split
    from ocp_snam.robots import make_robot

    scenes, refs, n_problems = data
    st = Settings()
    env = environment("ring", st, scenes)
    X, Y, sc = pairs(refs, env, st)
    assert X.shape == (n_problems * N, env.observation_space.shape[0]) and Y.shape == (n_problems * N, 2)
    assert np.all(np.abs(X) <= 1) and np.all(np.abs(Y) <= 1)
    with h5py.File(refs) as f:
        pid = sorted(f["problems"])[0]
        g = f["problems"][pid]
        x, u, p = (np.asarray(g[k]) for k in ("relax/x", "relax/u", "p"))
        nx = x.shape[1]
        obs = p[nx + 7:].reshape(-1, 3)
        obs = np.c_[obs[obs[:, 2] > 0], np.ones(int((obs[:, 2] > 0).sum()))]
        robot = make_robot(str(g.attrs["kind"]), float(p[nx + 2]), st)
    for k in (0, 1, 7, N - 1):
        v_in = u[k - 1, :2] if k else np.zeros(2)
        expect = env.observation_at(robot, x[k], v_in, p[nx:nx + 2], obs)
        np.testing.assert_allclose(X[k], expect, rtol=0, atol=1e-6)
        # the Kin action commands the knot's own velocity (RingEnv: v_des = a v_max)
        np.testing.assert_allclose(Y[k] * env.v_max, np.clip(u[k, :2], -env.v_max, env.v_max), atol=1e-6)
    tr, va = split(sc, 0.34, 0)
    assert len(tr) + len(va) == len(sc) and len(va) > 0
    assert not {sc[i] for i in tr} & {sc[i] for i in va}


def test_a_resumed_regression_is_the_uninterrupted_one(data, tmp_path):
    from stable_baselines3 import PPO

    from learners.rl.regression import train_regression

    scenes, refs, _ = data
    st = build(overrides={"rl.vreg_batch": 16, "learner.val_every": 2, "learner.checkpoint_every": 3})
    a = train_regression("ring", refs, scenes, tmp_path / "a", 6, seed=2, settings=st, snapshots=(3,),
                         progress=False)
    train_regression("ring", refs, scenes, tmp_path / "b", 3, seed=2, settings=st, progress=False)
    b = train_regression("ring", refs, scenes, tmp_path / "b", 6, seed=2, settings=st, progress=False)
    pa, pb = (PPO.load(m, device="cpu").policy.state_dict() for m in (a, b))
    assert pa.keys() == pb.keys()
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k
    rows = (tmp_path / "a" / "progress.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["2", "4", "6"]
    assert all(math.isfinite(float(x)) for r in rows[1:] for x in r.split(",")[1:])
    assert (tmp_path / "a" / "snapshots" / "model_3.zip").is_file() and (tmp_path / "a" / "curves.png").is_file()
    # the value network and the log std stay as initialised (a fresh model of the same seed); the actor moved
    from learners.rl.regression import environment
    from learners.rl.train import policy_kwargs

    fresh = PPO("MlpPolicy", environment("ring", st, scenes), seed=2, device="cpu",
                policy_kwargs=policy_kwargs("set", st)).policy.state_dict()
    frozen = [k for k in pa if k.startswith(("value_net", "mlp_extractor.value_net", "log_std"))]
    assert len(frozen) >= 3
    for k in frozen:
        assert torch.equal(pa[k], fresh[k]), k
    assert not torch.equal(pa["action_net.weight"], fresh["action_net.weight"])


def test_the_harness_runs_it_as_vreg_kin_and_refuses_bad_input(data, tmp_path, capsys):
    scenes, refs, _ = data
    out = tmp_path / "run"
    assert main(["rl", "regress", "--task", "ring", "--refs", str(refs), "--scenes", str(scenes), "--steps", "2",
                 "--out", str(out), "--set", "rl.vreg_batch=8"]) == 0
    ev = tmp_path / "eval"
    assert main(["evaluate", "--split", "train", "--n", "1", "--pairs", "1", "--seed", "5", "--methods", "vreg-kin",
                 "--workers", "1", "--checkpoint", str(out), "--out", str(ev), "--set", "sim.n_max=30"]) == 0
    rows = (ev / "episodes.csv").read_text().splitlines()
    assert len(rows) == 2 and "vreg-kin" in rows[1]
    capsys.readouterr()
    # a regression folder is not a PPO run, nor the other way round
    assert main(["evaluate", "--split", "train", "--n", "1", "--pairs", "1", "--methods", "ppo-kin",
                 "--checkpoint", str(out), "--out", str(tmp_path / "e2")]) == 2
    assert "vreg-kin" in capsys.readouterr().err
    assert main(["rl", "regress", "--task", "ring", "--refs", str(tmp_path / "none.h5"), "--scenes", str(scenes),
                 "--steps", "2", "--out", str(tmp_path / "r2")]) == 2
    assert main(["rl", "regress", "--task", "ring", "--refs", str(refs), "--scenes", str(scenes), "--steps", "2",
                 "--seed", "1", "--out", str(out)]) == 2            # another configuration in --out
