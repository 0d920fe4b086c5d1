"""Identifiability through g_xi (issue 20, item 7): trained on windows that the surrogate itself generated from
known weights, the navigator recovers the excited weights; a weight whose regression column is never excited
(Assumption PE fails: the Gram matrix is singular) stays at its prior.

The setup is :func:`learners.surrogate.identifiability_setup`: the point agent, 12 scenes of 5 discs plus one disc
far from all of them (never approached), 40 windows of H = 6 knots (0.6 s) per scene from starts within dhat of a
disc with momentum in a random direction; truth beta = 2, mu = 1.5, alpha = 6 for every disc, no port force.
Trained on 9 scenes with the rollout terms only, Adam lr 3e-3, batch 32, a small encoder; measured on the 3
held-out scenes' windows.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from learners.surrogate import IDENT_TRUTH as TRUTH  # noqa: E402
from learners.surrogate import fit, gram_matrix, identifiability_setup, learned_weights  # noqa: E402

STEPS = 300


@pytest.fixture(scope="module")
def setup():
    S, robot, train, held = identifiability_setup()
    nets, avg = {}, {}
    for seed in (0, 1):
        probes = []

        def probe(n, net, probes=probes):       # the medians over the last third of the run, every 10 steps
            if n >= 2 * STEPS // 3 and n % 10 == 0:
                L = learned_weights(net, held, S)
                probes.append([np.median(L["beta"]), np.median(L["mu"]), np.median(L["alpha"][:, 2])])

        nets[seed] = fit(train, S, STEPS, seed, callback=probe)
        avg[seed] = dict(zip(("beta", "mu", "alpha"), np.mean(probes, axis=0)))
    return S, robot, train, held, nets, avg


def test_the_data_are_the_surrogates_and_excite_all_but_the_far_disc(setup):
    """The windows start at rest shape within dhat of a disc; the Gram matrix of one scene's visited states has an
    exactly zero column for the far disc (so it is singular) and is positive definite without it."""
    S, robot, train, held, _, _ = setup
    assert len(train) >= 300 and len(held) >= 100
    assert np.mean([len(w.active) > 0 for w in train]) > 0.9
    G, names = gram_matrix([w for w in train if w.scene == "0"], S)
    far = names.index("alpha_5")
    assert G[far, far] == 0.0 and np.linalg.eigvalsh(G)[0] == pytest.approx(0.0, abs=1e-12)
    keep = [i for i in range(len(names)) if i != far]
    ev = np.linalg.eigvalsh(G[np.ix_(keep, keep)])
    assert ev[0] > 0.5, ev


def test_trained_navigator_recovers_the_excited_weights(setup, record_property):
    """On the held-out scenes, the median learned beta, mu and active alpha, averaged over the last third of the
    run (Adam at a constant lr leaves them jittering by up to about 15% from step to step), lie within 8% of the
    truth for both seeds (measured: at most 4.2% for seed 0, 4.3% for seed 1), from a prior (the fixed weights beta 1, mu 4, alpha 10) that is 50-170% off; and
    training lowered the rollout error fivefold. Measured 2026-12-21: docs/learner.md."""
    S, _, _, held, nets, avg = setup
    for seed, (net, rows) in nets.items():
        rel = {k: abs(avg[seed][k] / TRUTH[k] - 1.0) for k in TRUTH}
        record_property(f"seed{seed}_rel_err", rel)
        print(seed, avg[seed], rel)
        assert max(rel.values()) < 0.08, (seed, avg[seed])
        first, last = np.mean([r["vel"] for r in rows[:20]]), np.mean([r["vel"] for r in rows[-20:]])
        assert last < 0.2 * first


def test_the_unexcited_weights_stay_at_their_prior(setup):
    """By construction, checked: the point agent has no shape energy, so lambda's column is 0, its head gets no
    gradient, and the learned lambda is exactly the prior (10) for every window and seed; the far disc is never
    within dhat, so it is never a token row and the policy gives it the prior's alpha."""
    S, _, _, held, nets, _ = setup
    for net, _ in nets.values():
        L = learned_weights(net, held, S)
        assert np.all(L["lam"] == pytest.approx(S.weights.lam, abs=1e-6))
        assert not any(5 in w.active for w in held)
        assert net.rest_alpha == pytest.approx(S.weights.alpha)
