"""The navigator g_xi (learners/navigator.py): a set function of the obstacle tokens, with nonnegative heads."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from learners.navigator import Navigator, batch_tokens  # noqa: E402
from ocp_snam.settings import LearnerSettings  # noqa: E402

S = LearnerSettings()


def context(rng, c: int) -> np.ndarray:
    """Tokens (1 + c, 6) shaped like build_tokens' (robot row: exit offset, velocity, scale, shape clearance)."""
    t = np.zeros((1 + c, 6))
    t[0] = (*rng.normal(size=2), *rng.normal(size=2) * 0.3, rng.uniform(0.6, 1.0), rng.uniform(0.0, 0.3))
    t[1:, :2] = rng.normal(size=(c, 2))
    t[1:, 2] = rng.uniform(0.1, 0.4, c)
    t[1:, 3] = rng.uniform(0.0, 0.3, c)
    t[1:, 4] = 1.0
    return t


def generic(seed: int) -> Navigator:
    """A navigator away from its prior (random heads), as training leaves it."""
    torch.manual_seed(seed)
    net = Navigator(S)
    for head in net.heads():
        torch.nn.init.normal_(head.weight, std=0.5)
        torch.nn.init.normal_(head.bias, std=0.5)
    return net


def run(net, tokens):
    X, pad = batch_tokens(tokens, S.clr_cap)
    with torch.no_grad():
        return net(X, pad), pad


def test_heads_are_nonnegative_with_their_floors_and_padding_gets_no_barrier():
    net = generic(0).eval()
    rng = np.random.default_rng(0)
    out, pad = run(net, [context(rng, 5), context(rng, 2), context(rng, 0)])
    assert out["alpha"].shape == (3, 5) and out["beta"].shape == (3,) and out["u_f"].shape == (3, 2)
    real = ~pad[:, 1:]
    assert (out["alpha"][real] >= S.alpha_floor).all() and (out["alpha"][~real] == 0).all()
    assert (out["lam"] >= S.lam_floor).all() and (out["beta"] >= S.beta_floor).all() and (out["mu"] >= 0).all()
    assert (out["u_f"].abs() <= S.u_max).all()


def test_permuting_obstacles_permutes_alpha_and_padding_changes_nothing():
    net = generic(1).eval()
    rng = np.random.default_rng(1)
    t = context(rng, 6)
    perm = rng.permutation(6)
    tp = np.vstack([t[:1], t[1:][perm]])
    a, _ = run(net, [t])
    b, _ = run(net, [tp])
    c, _ = run(net, [t, context(rng, 11)])        # the same context, padded to 11 obstacles in a batch
    np.testing.assert_allclose(b["alpha"][0].numpy(), a["alpha"][0].numpy()[perm], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(c["alpha"][0, :6].numpy(), a["alpha"][0].numpy(), rtol=1e-5, atol=1e-6)
    for k in ("beta", "lam", "mu", "u_f"):
        np.testing.assert_allclose(b[k][0].numpy(), a[k][0].numpy(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(c[k][0].numpy(), a[k][0].numpy(), rtol=1e-5, atol=1e-6)
    # and the obstacles matter: moving one changes the outputs
    t2 = t.copy()
    t2[1, :2] += 0.5
    d, _ = run(net, [t2])
    assert abs(float(d["beta"][0] - a["beta"][0])) > 1e-6


def test_non_finite_shape_clearance_is_capped_and_every_parameter_gets_a_gradient():
    net = generic(2)
    rng = np.random.default_rng(2)
    t = context(rng, 3)
    t[0, 5] = np.inf
    X, pad = batch_tokens([t, context(rng, 1)], S.clr_cap)
    assert float(X[0, 0, 5]) == S.clr_cap and torch.isfinite(X).all()
    out = net(X, pad)
    loss = sum(v.square().sum() for v in out.values())
    loss.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0
               for p in net.parameters())
    assert {id(p) for h in net.heads() for p in h.parameters()} < {id(p) for p in net.parameters()}


def test_an_untrained_navigator_gives_the_fixed_weights_on_any_context():
    """The heads start at zero, so g_xi starts at its prior: the fixed weights (and u_f = 0), whatever the
    tokens; a prior at or below a floor gives the floor plus 1e-3."""
    from learners.navigator import prior_of
    from ocp_snam.settings import WeightSettings

    rng = np.random.default_rng(4)
    for prior in (WeightSettings(), WeightSettings(beta=2.5, lam=0.05, alpha=3.0, mu=0.0)):
        torch.manual_seed(4)
        net = Navigator(S, prior_of(prior)).eval()
        out, pad = run(net, [context(rng, 4), context(rng, 1), context(rng, 0)])
        assert torch.allclose(out["beta"], torch.tensor(prior.beta))
        for k in ("lam", "mu"):
            v, floor = getattr(prior, k), getattr(S, f"{k}_floor")
            assert torch.allclose(out[k], torch.tensor(v if v > floor else floor + 1e-3))
        assert torch.allclose(out["alpha"][~pad[:, 1:]], torch.tensor(prior.alpha))
        assert (out["u_f"] == 0).all()


def test_the_inference_path_equals_the_modules_bit_for_bit():
    """encode's inference path (the fused layer kernel without the modules' checks) against the modules' own call
    in eval mode without gradients, which takes PyTorch's fused path itself; padded batches and batch 1."""
    net = generic(3).eval()
    rng = np.random.default_rng(3)
    for tokens in ([context(rng, 4), context(rng, 1), context(rng, 0)], [context(rng, 3)], [context(rng, 0)]):
        X, pad = batch_tokens(tokens, S.clr_cap)
        with torch.no_grad():
            assert net._fast()
            fast = net.encode(X[:, :1], X[:, 1:], pad)
            h = torch.cat([net.robot_in(X[:, :1]), net.obstacle_in(X[:, 1:])], dim=1)
            slow = net.encoder(h, src_key_padding_mask=pad)
        assert torch.equal(fast, slow)
        with torch.enable_grad():          # with gradients (training), the modules' path
            assert not net._fast()


def test_the_kept_kernel_arguments_follow_the_parameters():
    """The inference path keeps the fused kernel's arguments: an in-place change of a parameter (what an optimiser
    step or load_state_dict does) is seen, and a conversion (.double()) drops them; either way the path still
    equals the modules' own call bit for bit."""
    net = generic(5).eval()
    X, pad = batch_tokens([context(np.random.default_rng(5), 3), context(np.random.default_rng(6), 1)], S.clr_cap)

    def both(x):
        with torch.no_grad():
            fast = net.encode(x[:, :1], x[:, 1:], pad)
            h = torch.cat([net.robot_in(x[:, :1]), net.obstacle_in(x[:, 1:])], dim=1)
            return fast, net.encoder(h, src_key_padding_mask=pad)

    before, _ = both(X)
    with torch.no_grad():
        net.encoder.layers[1].linear1.weight.mul_(1.5)
        net.robot_in.bias.add_(0.25)
    fast, slow = both(X)
    assert torch.equal(fast, slow) and not torch.equal(fast, before)
    net.double()
    fast, slow = both(X.double())
    assert fast.dtype == torch.float64 and torch.equal(fast, slow)


def test_the_heads_are_the_per_weight_formula_bit_for_bit():
    """forward's heads against w = floor + (w0 - floor) softplus(g) / log 2 written out weight by weight (the
    module doc), float32 and float64, away from the prior."""
    import math

    for dtype in (torch.float32, torch.float64):
        net = generic(7).to(dtype).eval()
        X, pad = batch_tokens([context(np.random.default_rng(7), 4), context(np.random.default_rng(8), 0)],
                              S.clr_cap, dtype=dtype)
        with torch.no_grad():
            out = net(X, pad)
            h = net.encode(X[:, :1], X[:, 1:], pad)
            g = net.robot_head(h[:, 0])
            a = net.alpha_head(h[:, 1:]).squeeze(-1)

        def w(v, name):
            return getattr(S, f"{name}_floor") + net._span(name) * torch.nn.functional.softplus(v) / math.log(2.0)

        for i, name in enumerate(("beta", "lam", "mu")):
            assert torch.equal(out[name], w(g[:, i], name))
        assert torch.equal(out["alpha"], w(a, "alpha").masked_fill(pad[:, 1:], 0.0))
        assert torch.equal(out["u_f"], S.u_max * torch.tanh(g[:, 3:5]))


def test_an_odd_number_of_heads_keeps_the_modules_path():
    from dataclasses import replace

    net = Navigator(replace(S, heads=3)).eval()
    with torch.no_grad():
        assert not net._fast()
        out, _ = run(net, [context(np.random.default_rng(4), 2)])
    assert torch.isfinite(out["beta"]).all()


def test_the_numpy_inference_equals_the_torch_forward_to_float32_round_off():
    """learners.inference.NumpyNavigator (what the online loop's queries run) gives the torch module's outputs
    for one context, 0 to 8 obstacles, to float32 round-off (the module runs float32, the copy float64); after an
    in-place change of the heads (a test-time head update), ``refresh_heads`` follows it. A weight of the copy
    that were wrong (a transposed matrix, a missed bias, the wrong scale) would be off by O(1)."""
    from learners.inference import NumpyNavigator
    from learners.navigator import cap_tokens

    net = generic(3).eval()
    fast = NumpyNavigator(net)
    rng = np.random.default_rng(3)

    def compare():
        worst = 0.0
        for c in range(9):
            t = context(rng, c)
            t[0, 5] = np.inf if c == 4 else t[0, 5]           # a capped shape clearance too
            out, _ = run(net, [t])
            got = fast(cap_tokens(t, S.clr_cap))
            assert got["alpha"].shape == (c,) and got["u_f"].shape == (2,)
            for k in ("beta", "lam", "mu"):
                np.testing.assert_allclose(got[k], float(out[k][0]), rtol=1e-5, err_msg=k)
            np.testing.assert_allclose(got["u_f"], out["u_f"][0].double().numpy(), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(got["alpha"], out["alpha"][0].double().numpy(), rtol=1e-5)
            X, pad = batch_tokens([t], S.clr_cap)
            h = net.encode(X[:, :1], X[:, 1:], pad)[0].double().numpy()
            worst = max(worst, float(np.abs(fast.encode(cap_tokens(t, S.clr_cap)) - h).max()))
        assert worst < 1e-5
        return worst

    with torch.no_grad():
        compare()
        for head in net.heads():
            head.weight.add_(0.3)
        stale = fast(cap_tokens(context(rng, 2), S.clr_cap))
        fast.refresh_heads()
        compare()
    t = context(rng, 2)
    out, _ = run(net, [t])
    assert abs(stale["beta"] - float(out["beta"][0])) > 1e-3   # the stale copy differed: the refresh mattered


def test_the_learned_policy_gives_the_same_weights_with_either_inference():
    """LearnedPolicy's default NumPy inference and its torch one map a context to the same Weights (alpha for
    every known obstacle: the network's for the active ones, the prior's for the rest) to float32 round-off;
    an unknown engine is an input error."""
    from learners.policy import LearnedPolicy
    from ocp_snam.errors import InputError
    from ocp_snam.sim.policy import Context

    net = generic(4)
    rng = np.random.default_rng(4)
    pols = [LearnedPolicy(net, None, 0.3, inference=e) for e in ("numpy", "torch")]
    for c in (0, 1, 3):
        obs = np.column_stack([rng.normal(size=(6, 2)), rng.uniform(0.1, 0.4, 6), np.ones(6)])
        active = rng.choice(6, c, replace=False)
        ctx = Context(np.zeros(3), np.zeros(3), np.ones(2), obs, active=active, tokens=context(rng, c))
        a, b = (p(ctx) for p in pols)
        for k in ("beta", "lam", "mu"):
            np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-5)
        np.testing.assert_allclose(a.alpha, b.alpha, rtol=1e-5)
        np.testing.assert_allclose(a.u_f, b.u_f, rtol=1e-5, atol=1e-6)
        rest = np.setdiff1d(np.arange(6), active)
        assert (a.alpha[rest] == net.rest_alpha).all() and a.alpha.dtype == np.float64
    with pytest.raises(InputError):
        LearnedPolicy(net, None, 0.3, inference="onnx")
