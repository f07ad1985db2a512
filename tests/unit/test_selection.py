import numpy as np
import pytest

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.search import ElastSearch, plan
from elast_ompl.planner.selection import GOAL, SPARSE, UNIFORM, NodeSelector


def line_selector(p_uniform, p_sparse, p_goal):
    """Five nodes on a line; node 4 is closest to the goal; node 0 has the most neighbours."""
    sel = NodeSelector(np.array([10.0, 0.0]), p_uniform, p_sparse, p_goal)
    states = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]], np.float32)
    pa = np.array([1, 2, 3])  # node 0 has three neighbours, 1-3 one each, 4 none
    pb = np.array([0, 0, 0])
    sel.add_nodes(states, pa, pb)
    return sel


def test_neighbour_counts_and_goal_closest():
    sel = line_selector(0.2, 0.78, 0.02)
    assert list(sel.count[:5]) == [4, 2, 2, 2, 1]
    assert sel.closest == 4 and sel.closest_dist == pytest.approx(6.0)


def test_modes_follow_the_probabilities():
    sel = line_selector(0.2, 0.78, 0.02)
    rng = np.random.default_rng(0)
    _, modes = sel.select(rng, 200_000)
    freq = np.bincount(modes, minlength=3) / modes.size
    assert freq[UNIFORM] == pytest.approx(0.2, abs=0.01)
    assert freq[SPARSE] == pytest.approx(0.78, abs=0.01)
    assert freq[GOAL] == pytest.approx(0.02, abs=0.002)


def test_goal_mode_picks_the_goal_closest_node():
    sel = line_selector(0.0, 0.0, 1.0)
    nodes, _ = sel.select(np.random.default_rng(0), 100)
    assert np.all(nodes == 4)


def test_sparse_mode_weights_by_inverse_neighbour_count():
    sel = line_selector(0.0, 1.0, 0.0)
    nodes, _ = sel.select(np.random.default_rng(0), 200_000)
    freq = np.bincount(nodes, minlength=5) / nodes.size
    w = 1.0 / np.array([4, 2, 2, 2, 1])
    assert np.allclose(freq, w / w.sum(), atol=0.01)


def test_counts_maintained_incrementally_match_a_recount(fake, query):
    search = ElastSearch(fake, *query, ElastCfg(n_iter=1500, seed=1))
    res = search.run()
    z = res.tree.states
    d = np.linalg.norm(z[:, None] - z[None], axis=2)
    recount = (d <= search.r_neigh).sum(axis=1)
    assert np.array_equal(res.tree.neighbour_count, recount)


def test_p_goal_one_only_ever_expands_the_goal_closest_node(fake, query):
    search = ElastSearch(fake, *query, ElastCfg(n_iter=600, p_uniform=0.0, p_sparse=0.0,
                                                p_goal=1.0, seed=0))
    search.run()
    assert search.selector.mode_counts[GOAL] == 600
    # a pure goal-greedy search runs into the wall and stays on the near side
    x = fake.positions(search.tree.states[: search.tree.n])[:, 0]
    assert x.max() < 0.0


def test_sparse_selection_explores_wider(fake, query):
    """D.5: without p_sparse the tree covers less of the free space (same iterations)."""
    def coverage(cfg):
        cells = []
        for seed in range(3):
            res = plan(fake, *query, cfg.replace(seed=seed))
            p = fake.positions(res.tree.states)
            cells.append(len({(int(a), int(b)) for a, b in np.floor((p + 1) / 0.2)}))
        return np.mean(cells)

    sparse = coverage(ElastCfg(n_iter=2000))
    uniform = coverage(ElastCfg(n_iter=2000, p_uniform=0.98, p_sparse=0.0))
    assert sparse > 1.15 * uniform


def test_select_draws_the_same_stream_as_the_mask_formulation():
    """select() fills the modes' positions from one stream: rng.random(k) for the modes,
    rng.integers for uniform, rng.random for sparse (the original formulation)."""
    sel = line_selector(0.2, 0.78, 0.02)
    for seed in range(20):
        k = 1 + seed * 3
        nodes, modes = sel.select(np.random.default_rng(seed), k)
        rng = np.random.default_rng(seed)
        u = rng.random(k)
        m = (u >= sel.cum[0]).astype(np.int8) + (u >= sel.cum[1])
        ref = np.empty(k, np.int64)
        nu, ns = int((m == UNIFORM).sum()), int((m == SPARSE).sum())
        if nu:
            ref[m == UNIFORM] = rng.integers(0, sel.n, nu)
        if ns:
            w = np.cumsum(1.0 / sel.count[: sel.n])
            ref[m == SPARSE] = np.minimum(np.searchsorted(w, rng.random(ns) * w[-1], "right"),
                                          sel.n - 1)
        ref[m == GOAL] = sel.closest
        assert np.array_equal(nodes, ref) and np.array_equal(modes, m)
        assert np.array_equal(sel.select_nodes(np.random.default_rng(seed), k), ref)
