"""Held expansions (``ElastCfg.min_duration``/``max_duration``) and the step cost, on a
problem whose latent is compressed where the task starts (the shape of Button's start)."""

import numpy as np
import pytest

from elast_ompl import ElastCfg, ElastSearch, plan
from elast_ompl.planner.result import REPLAY_ATOL
from elast_ompl.planner.tree import EdgeKind
from elast_ompl.testing import FakeLatentModel, SlowStartModel


@pytest.fixture(scope="module")
def slow():
    return SlowStartModel()


def held(n_iter=1500, lo=3, hi=3, **kw):
    return ElastCfg(n_iter=n_iter, min_duration=lo, max_duration=hi, **kw)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_step_expansions_stay_at_a_compressed_start_and_held_ones_leave(slow, seed):
    zs, zg = slow.query()
    one = plan(slow, zs, zg, ElastCfg(n_iter=1500, seed=seed))
    assert not one.solved and one.n_nodes == 1  # every child lies within r_discard
    assert one.n_discarded > 1000
    r = plan(slow, zs, zg, held(seed=seed))
    assert r.exact, r.summary()
    assert slow.wall_crossings(r.latents) == 0


def test_a_held_path_lists_every_step_and_replays(slow):
    zs, zg = slow.query()
    s = ElastSearch(slow, zs, zg, held(lo=2, hi=5))
    r = s.run()
    assert r.exact
    s.tree.check_consistency()
    assert (s.tree.duration[1:s.tree.n] > 1).any() and len(s.tree.via) > 0
    assert r.latents.shape == (len(r.actions) + 1, slow.latent_dim)
    prop = r.edge_kinds == EdgeKind.PROPAGATED
    # every step of a held edge is the ensemble mean of the step before: it replays
    assert r.replay_error[prop].max() < REPLAY_ATOL
    # the path is longer in steps than the tree path is in nodes
    node_path = s.tree.path_to(s.goal_nodes[s.best_goal()[0]])
    assert len(r.actions) > len(node_path)
    snap = r.tree
    assert snap.duration.shape == (snap.n_nodes,) and snap.duration.min() == 1
    assert 2 <= snap.duration.max() <= 5


def test_every_step_of_a_hold_is_density_checked():
    m = FakeLatentModel()
    zs, zg = m.embed(np.array([[-0.6, -0.6], [0.6, -0.6]]))
    r = plan(m, zs, zg, held(n_iter=6000, lo=4, hi=4))
    assert r.exact
    assert m.wall_crossings(r.latents) == 0
    assert r.n_rejected_density > 0


def test_held_plans_are_deterministic(slow):
    zs, zg = slow.query()
    a = plan(slow, zs, zg, held(lo=1, hi=4, seed=3))
    b = plan(slow, zs, zg, held(lo=1, hi=4, seed=3))
    np.testing.assert_array_equal(a.latents, b.latents)
    np.testing.assert_array_equal(a.actions, b.actions)


def test_a_step_cost_buys_paths_of_fewer_steps(slow):
    zs, zg = slow.query()
    steps = {}
    for sc in (0.0, 2.0):
        runs = [plan(slow, zs, zg, held(n_iter=3000, lo=1, hi=4, step_cost=sc, seed=s))
                for s in range(3)]
        assert all(r.exact for r in runs)
        steps[sc] = sum(len(r.actions) for r in runs)
        # the cost counts the steps: at least step_cost * d_avg per step
        d_avg = slow.calibration.d_avg
        assert all(r.cost >= sc * d_avg * len(r.actions) - 1e-6 for r in runs)
    assert steps[2.0] < steps[0.0]


@pytest.mark.parametrize("bad, msg", [
    ({"min_duration": 0}, "min_duration must be a positive integer"),
    ({"max_duration": 2.5}, "max_duration must be a positive integer"),
    ({"min_duration": 4, "max_duration": 2}, "must not exceed max_duration"),
    ({"step_cost": -1.0}, "step_cost must be non-negative"),
])
def test_bad_durations_and_step_costs_are_refused(bad, msg):
    with pytest.raises(ValueError, match=msg):
        ElastCfg(**bad)


def test_env_defaults_carry_their_durations():
    cfg = ElastCfg.for_env("BlockS")
    assert (cfg.min_duration, cfg.max_duration, cfg.step_cost) == (1, 1, 0.0)
    assert cfg.mean_duration == 1.0
    assert ElastCfg(min_duration=2, max_duration=5).mean_duration == 3.5


def test_every_held_node_is_where_its_hold_leads():
    """Re-propagating each propagated node's parent through its held action for its
    duration lands on the node (near the support's rim, where long holds are rejected and
    short ones finish in the same batch)."""
    m = FakeLatentModel()
    zs, zg = m.embed(np.array([[0.8, 0.8], [-0.6, -0.6]]))
    s = ElastSearch(m, zs, zg, held(n_iter=2000, lo=1, hi=8))
    s.run()
    t = s.tree
    assert sum(s.n_rejected.values()) > 0  # some holds were rejected on the way
    prop = [i for i in range(1, t.n) if t.kind[i] == EdgeKind.PROPAGATED]
    assert len(prop) > 50 and (t.duration[prop] > 1).any() and (t.duration[prop] == 1).any()
    for i in prop:
        z = t.states[t.parent[i]][None]
        for _ in range(int(t.duration[i])):
            z = m.predict(z, t.action[i][None]).mean(0)
        np.testing.assert_allclose(z[0], t.states[i], atol=1e-5)


def test_a_short_hold_keeps_its_state_when_every_longer_one_fails():
    """Durations (1, 3): the 3-step hold is rejected at its first step, so no row propagates
    after step 1; the 1-step hold's state is still its own first step."""
    m = FakeLatentModel()
    root = m.embed(np.array([[0.85, 0.85]]))[0]
    s = ElastSearch(m, root, m.embed(np.array([[-0.6, -0.6]]))[0], held(lo=1, hi=3))
    parents = np.zeros(2, np.int64)
    actions = np.array([[-0.5, 0.0], [1.0, 1.0]], np.float32)  # the second leaves the support
    z_new, ok = s.expand_held(parents, actions, np.array([1, 3]))
    assert ok.tolist() == [True, False]
    want = m.predict(root[None], actions[:1]).mean(0)[0]
    np.testing.assert_allclose(z_new[0], want, atol=1e-6)
