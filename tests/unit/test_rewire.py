import numpy as np
import pytest

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.rewire import choose_parent, rewire, screen_edges
from elast_ompl.planner.search import plan
from elast_ompl.planner.tree import EdgeKind, Tree


def detour_tree() -> Tree:
    """0 -> 1 -> 2 -> 3 as a detour (unit edges), and node 4 = 0 + a short hop."""
    t = Tree(dim=2, action_dim=1)
    t.add_root(np.array([0.0, 0.0]))
    t.add(np.array([0.0, 1.0]), 0, np.zeros(1), EdgeKind.PROPAGATED, 1.0)
    t.add(np.array([1.0, 1.0]), 1, np.zeros(1), EdgeKind.PROPAGATED, 1.0)
    t.add(np.array([1.0, 0.0]), 2, np.zeros(1), EdgeKind.PROPAGATED, 1.0)
    t.add(np.array([0.5, 0.0]), 0, np.zeros(1), EdgeKind.PROPAGATED, 0.5)
    return t


def test_choose_parent_takes_the_cheapest_valid_candidate():
    t = detour_tree()
    acts = np.array([[1.0], [2.0]])
    parent, elen, act, kind = choose_parent(t, 3, 1.0, np.zeros(1), [4, 0], [0.6, 1.2], acts, 1e-9)
    # via 3: 4.0, via 4: 0.5 + 0.6 = 1.1, via 0: 1.2
    assert (parent, elen, kind) == (4, 0.6, EdgeKind.REWIRED) and act[0] == 1.0


def test_choose_parent_keeps_the_propagated_edge_when_nothing_is_better():
    t = detour_tree()
    parent, _, _, kind = choose_parent(t, 4, 0.1, np.zeros(1), [3], [0.1], np.zeros((1, 1)), 1e-9)
    assert (parent, kind) == (4, EdgeKind.PROPAGATED)


def test_rewire_lowers_costs_through_the_new_node_and_propagates():
    t = detour_tree()
    t.add(np.array([1.0, 2.0]), 2, np.zeros(1), EdgeKind.PROPAGATED, 1.0)  # 5, child of 2
    n = rewire(t, 4, [2, 3], [1.2, 0.5], np.array([[7.0], [8.0]]), 1e-9)
    # 3: 3.0 -> 0.5 + 0.5 = 1.0; 2: 2.0 -> 1.7 (then 5 follows: 3.0 -> 2.7)
    assert n == 2
    assert t.parent[3] == 4 and t.cost[3] == pytest.approx(1.0) and t.action[3, 0] == 8.0
    assert t.parent[2] == 4 and t.cost[5] == pytest.approx(2.7)
    t.check_consistency()


def test_screen_keeps_only_edges_that_could_lower_a_cost():
    cost = np.array([0.0, 1.0, 5.0])
    # new node k=0 propagated from node 2 (init cost 5.5); neighbours 1 (d 0.5) and 2
    scr = screen_edges(cost, 3, np.array([5.5]), np.array([2]), np.array([0, 0]),
                       np.array([1, 2]), np.array([0.5, 0.5]), 1e-9)
    assert list(scr.cp) == [True, False]  # via 1 costs 1.5 < 5.5; 2 is the propagated parent
    # lowest conceivable cost of k is 1.5: rewiring 2 (cost 5 > 1.5 + 0.5) may pay, 1 not
    assert list(scr.rw) == [False, True]


def test_rewiring_lowers_the_path_cost_over_seeds(fake, query):
    """D.4: with rewiring the solutions are shorter."""
    on, off = [], []
    for seed in range(4):
        a = plan(fake, *query, ElastCfg(n_iter=8000, seed=seed))
        b = plan(fake, *query, ElastCfg(n_iter=8000, seed=seed, rewire=False))
        assert a.exact
        on.append(a.cost)
        if b.exact:
            off.append(b.cost)
        assert np.all(b.tree.kind[1:] == EdgeKind.PROPAGATED)
        assert a.n_rewired > 0 and np.any(a.tree.kind == EdgeKind.REWIRED)
    assert off, "no exact solution without rewiring"
    assert np.mean(on) < 0.85 * np.mean(off)
