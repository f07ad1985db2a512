"""plan() on the analytic fake: exact and fast checks of the algorithm's promises."""

import subprocess
import sys
import time

import numpy as np
import pytest

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.result import REPLAY_ATOL, PlanStatus
from elast_ompl.planner.search import ElastSearch, plan
from elast_ompl.planner.transitions import ModelOutputError
from elast_ompl.planner.tree import EdgeKind
from elast_ompl.testing import FakeLatentModel


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_goes_around_the_wall_never_through_it(fake, query, seed):
    res = plan(fake, *query, ElastCfg(n_iter=8000, seed=seed))
    assert res.status is PlanStatus.EXACT and res.exact
    assert fake.wall_crossings(res.latents) == 0
    p = fake.positions(res.latents)
    assert p[:, 1].max() > fake.world.wall_top  # it had to pass above the wall
    assert np.allclose(res.latents[0], query[0]) and np.allclose(res.latents[-1], query[1])
    assert res.actions.shape == (len(res.latents) - 1, 2)
    assert res.edge_kinds[-1] == EdgeKind.GOAL
    # no node of the tree lies in the wall either
    assert not fake.world.in_wall(fake.positions(res.tree.states)).any()
    # cost is the latent length of the path; every path edge passes the density test
    seg = np.linalg.norm(np.diff(res.latents, axis=0), axis=1)
    assert res.cost == pytest.approx(seg.sum(), rel=1e-5)
    thr = fake.calibration.log_density_thresholds[2]
    assert np.all(fake.log_density(res.latents[:-1], res.latents[1:]) >= thr)


def test_propagated_edges_replay_exactly_policy_edges_are_flagged(fake, query):
    res = plan(fake, *query, ElastCfg(n_iter=8000))
    prop = res.edge_kinds == EdgeKind.PROPAGATED
    assert prop.any() and (~prop).any()
    assert np.all(res.replay_error[prop] < REPLAY_ATOL)
    assert res.n_policy_edges == int((~prop).sum())


def test_without_rejection_the_plan_cuts_through_the_wall(fake, query):
    """D.2: the same query without density/variance rejection takes the shortcut."""
    res = plan(fake, *query, ElastCfg(n_iter=5000, use_rejection=False))
    assert res.exact
    assert fake.wall_crossings(res.latents) > 0
    assert res.n_rejected_density == 0 and res.n_rejected_variance == 0


def test_rejection_counters_and_variance_rejection_near_the_rim(fake, query):
    res = plan(fake, *query, ElastCfg(n_iter=3000))
    assert res.n_rejected_density > 0 and res.n_rejected_variance > 0
    assert res.n_discarded > 0
    # the variance test keeps the tree off the rim outside the data's support
    p = fake.positions(res.tree.states)
    assert np.abs(p).max() < fake.world.support + 0.02


def test_single_model_turns_the_variance_test_off(fake, query):
    res = plan(fake, *query, ElastCfg(n_iter=1500, single_model=True))
    assert res.n_rejected_variance == 0 and res.n_rejected_density > 0


def test_same_seed_same_plan_other_seed_other_plan(fake, query):
    a = plan(fake, *query, ElastCfg(n_iter=2500, seed=7))
    b = plan(fake, *query, ElastCfg(n_iter=2500, seed=7))
    c = plan(fake, *query, ElastCfg(n_iter=2500, seed=8))
    assert np.array_equal(a.latents, b.latents) and np.array_equal(a.actions, b.actions)
    assert np.array_equal(a.tree.parent, b.tree.parent)
    assert a.tree.n_nodes != c.tree.n_nodes or not np.array_equal(a.tree.states, c.tree.states)


def test_time_limit_holds(fake, query):
    t0 = time.perf_counter()
    res = plan(fake, *query, ElastCfg(n_iter=10**7), ptc=0.2)
    elapsed = time.perf_counter() - t0
    assert elapsed < 0.5
    assert res.n_iter_done < 10**7


def test_callable_termination_condition_is_checked_every_batch(fake, query):
    calls = []

    def ptc():
        calls.append(1)
        return len(calls) > 3

    res = plan(fake, *query, ElastCfg(n_iter=10_000, batch_size=32), ptc=ptc)
    assert res.n_iter_done == 3 * 32


@pytest.mark.parametrize("goal", [(0.0, -0.5), (1.6, 0.0)], ids=["in-wall", "out-of-bounds"])
def test_unreachable_goal_gives_an_approximate_plan(fake, query, goal):
    z_goal = fake.embed(np.array([goal]))[0]
    res = plan(fake, query[0], z_goal, ElastCfg(n_iter=2000))
    assert res.status is PlanStatus.APPROXIMATE and not res.exact and res.solved
    assert res.goal_distance > 0 and "goal not reached" in res.message
    assert res.goal_distance == pytest.approx(np.linalg.norm(res.latents[-1] - z_goal), rel=1e-5)
    # the path ends at the tree node closest to the goal
    d = np.linalg.norm(res.tree.states - z_goal, axis=1)
    assert res.goal_distance == pytest.approx(d.min(), rel=1e-5)
    assert fake.wall_crossings(res.latents) == 0


def test_start_equal_to_goal_is_a_trivial_exact_plan(fake, query):
    res = plan(fake, query[0], query[0].copy(), ElastCfg())
    assert res.exact and res.trivial and res.n_iter_done == 0
    assert res.latents.shape == (1, fake.latent_dim) and res.actions.shape == (0, 2)
    assert "trivial" in res.message


def test_goal_next_to_the_start_connects_directly(fake, query):
    z_goal = fake.embed(np.array([(-0.55, -0.6)]))[0]
    res = plan(fake, query[0], z_goal, ElastCfg(n_iter=5000))
    assert res.exact and len(res.latents) == 2 and res.n_iter_done == 0  # already optimal
    assert res.edge_kinds.tolist() == [EdgeKind.GOAL]


@pytest.mark.parametrize("batch_size", [1, 7, 64])
def test_tree_invariants_hold_for_any_batch_size(fake, query, batch_size):
    search = ElastSearch(fake, *query, ElastCfg(n_iter=1200, batch_size=batch_size, seed=3))
    res = search.run()
    search.tree.check_consistency()
    z = res.tree.states
    d = np.linalg.norm(z[:, None] - z[None], axis=2)
    np.fill_diagonal(d, np.inf)
    assert d.min() >= search.r_discard * (1 - 1e-5)  # no two nodes within r_discard
    # non-root edges: propagated ones replay, rewired ones pass the density test
    kids = np.arange(1, res.tree.n_nodes)
    par = res.tree.parent[kids]
    rew = res.tree.kind[kids] == EdgeKind.REWIRED
    thr = fake.calibration.log_density_thresholds[2]
    assert np.all(fake.log_density(z[par[rew]], z[kids[rew]]) >= thr)
    assert np.all(np.linalg.norm(z[kids] - z[par], axis=1) <= search.r_neigh * 1.0001
                  + rew * 0 + (~rew) * 10)


def test_bad_inputs_are_refused_with_clear_errors(fake, query):
    with pytest.raises(ValueError, match=r"\(16,\)"):
        plan(fake, query[0][:3], query[1])
    with pytest.raises(ValueError, match="NaN"):
        plan(fake, np.full(16, np.nan, np.float32), query[1])
    with pytest.raises(ValueError, match="p_uniform"):
        ElastCfg(p_uniform=0.5)
    with pytest.raises(KeyError, match="calibrated values"):
        fake.calibration.log_density_threshold(4)


def test_nan_from_the_model_raises(query):
    broken = FakeLatentModel(nan_after=300)
    with pytest.raises(ModelOutputError, match="NaN"):
        plan(broken, *query, ElastCfg(n_iter=2000))


def test_plan_is_fast_on_the_fake(fake, query):
    plan(fake, *query, ElastCfg(n_iter=5000))
    times = []
    for seed in range(3):
        res = plan(fake, *query, ElastCfg(n_iter=5000, seed=seed))
        times.append(res.time_s)
    # generous: about 0.1 s on the 2-core dev machine (the fake's own calls are ~1/3 of it)
    assert np.median(times) < 1.0


def test_the_numpy_core_imports_without_ompl():
    code = ("import sys; from elast_ompl import plan, ElastCfg; import elast_ompl.testing; "
            "import elast_ompl.planner; "
            "print(any(m == 'ompl' or m.startswith('ompl.') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_plan_does_not_depend_on_the_neighbour_index(fake, query):
    """The dense screen and the grid return the same pairs in the same order: the same tree
    (the grid takes over from 4096 nodes; here from 64)."""
    from elast_ompl.planner.neighbors import RadiusIndex

    def run(min_fit):
        s = ElastSearch(fake, *query, ElastCfg(n_iter=3000, seed=5))
        s.index = RadiusIndex(cell=s.r_neigh, proj_dims=s.cfg.index_dims, min_fit=min_fit,
                              seed=s.cfg.seed)
        s.index.add(s.tree.states, s.tree.n)
        return s.run()

    a, b = run(4096), run(64)
    for name in ("states", "parent", "cost", "action", "kind", "neighbour_count"):
        assert np.array_equal(getattr(a.tree, name), getattr(b.tree, name)), name


def test_action_sampling_is_rng_uniform():
    """The batch's actions: low + (high - low) * rng.random(), the values of rng.uniform."""
    lo, hi = np.array([-1.0, -0.5], np.float32), np.array([1.0, 2.0], np.float32)
    a = np.random.default_rng(11).uniform(lo, hi, (1000, 2)).astype(np.float32)
    lo64 = lo.astype(np.float64)
    b = (lo64 + (hi.astype(np.float64) - lo64) * np.random.default_rng(11).random((1000, 2))
         ).astype(np.float32)
    assert np.array_equal(a, b)


def test_within_batch_discard_both_formulas(fake, query):
    """Up to 32 survivors: float64 differences; more: the centred expanded form. Both keep
    the candidates a one-at-a-time insertion would keep, with the same pairs."""
    s = ElastSearch(fake, *query, ElastCfg(n_iter=10, seed=0))
    rng = np.random.default_rng(2)
    for n in (5, 20, 40, 64):
        z = (query[0] + rng.normal(0, 0.6 * s.r_neigh, (n, 16))).astype(np.float32)
        cand = np.arange(n)
        kept, (pk, pj, pd) = s.discard_within_batch(z, cand, (np.zeros(0, np.int64),) * 2
                                                    + (np.zeros(0, np.float32),))
        keep = []
        for i in range(n):
            if all(np.linalg.norm(z[i] - z[j]) >= s.r_discard for j in keep):
                keep.append(i)
        assert kept.tolist() == keep
        zk = z[kept]
        d = np.linalg.norm(zk[:, None] - zk[None], axis=2)
        kk, jj = np.nonzero(np.tril(d <= s.r_neigh, -1))
        got = sorted(zip(pk.tolist(), (pj - s.tree.n).tolist()))
        assert got == sorted(zip(kk.tolist(), jj.tolist()))
        assert np.allclose(pd, d[pk, pj - s.tree.n], atol=1e-5)
