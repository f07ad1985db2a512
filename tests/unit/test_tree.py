import numpy as np
import pytest

from elast_ompl.planner.tree import EdgeKind, Tree


def chain_tree(n: int = 6) -> Tree:
    """0 - 1 - 2 - ... on the x axis, unit edges."""
    t = Tree(dim=2, action_dim=1, capacity=2)
    t.add_root(np.zeros(2))
    for i in range(1, n):
        t.add(np.array([i, 0.0]), i - 1, np.array([1.0]), EdgeKind.PROPAGATED, 1.0)
    return t


def test_add_grows_capacity_and_keeps_data():
    t = chain_tree(40)
    assert t.n == 40 and t.capacity >= 40
    assert np.allclose(t.cost[:40], np.arange(40))
    assert list(t.path_to(5)) == [0, 1, 2, 3, 4, 5]
    t.check_consistency()


def test_add_many_matches_add():
    t = chain_tree(3)
    t.add_many(np.array([[5.0, 1], [6, 1]]), np.array([2, 0]), np.zeros((2, 1)),
               EdgeKind.PROPAGATED, np.array([0.5, 2.0]))
    assert np.allclose(t.cost[3:5], [2.5, 2.0])
    assert set(t.subtree(2)) == {2, 3}
    t.check_consistency()


def test_reparent_shifts_the_whole_subtree():
    t = chain_tree(6)  # costs 0..5
    shortcut = t.add(np.array([0.0, 1.0]), 0, np.array([0.0]), EdgeKind.PROPAGATED, 0.5)
    delta = t.reparent(3, shortcut, np.array([9.0]), 1.0)  # 3: cost 3 -> 1.5
    assert delta == pytest.approx(1.5)
    assert t.parent[3] == shortcut and t.kind[3] == EdgeKind.REWIRED
    assert t.action[3, 0] == 9.0
    assert np.allclose(t.cost[[3, 4, 5]], [1.5, 2.5, 3.5])  # descendants follow
    assert set(t.subtree(2)) == {2}  # 3 left 2's children
    assert list(t.path_to(5)) == [0, shortcut, 3, 4, 5]
    t.check_consistency()


def test_snapshot_is_a_copy():
    t = chain_tree(4)
    s = t.snapshot()
    t.cost[1] = 99.0
    assert s.cost[1] == 1.0 and s.n_nodes == 4
    assert list(s.path_to(3)) == [0, 1, 2, 3]


def test_consistency_check_catches_a_broken_cost():
    t = chain_tree(4)
    t.cost[2] = 7.0
    with pytest.raises(AssertionError):
        t.check_consistency()


def test_child_lists_follow_reparenting_and_big_subtrees_shift():
    t = Tree(dim=2, action_dim=1)
    t.add_root(np.zeros(2))
    hub = t.add(np.array([1.0, 0.0]), 0, np.zeros(1), EdgeKind.PROPAGATED, 5.0)
    for i in range(20):  # a subtree of 20 nodes under hub (more than the scalar path)
        t.add(np.array([2.0, i]), hub if i < 10 else hub + 1 + (i - 10),
              np.zeros(1), EdgeKind.PROPAGATED, 1.0)
    short = t.add(np.array([0.5, 0.0]), 0, np.zeros(1), EdgeKind.PROPAGATED, 0.5)
    before = t.cost[: t.n].copy()
    sub = t.subtree(hub)
    delta = t.reparent(hub, short, np.ones(1), 1.0)  # 5 -> 1.5
    assert delta == pytest.approx(3.5)
    assert np.allclose(t.cost[sub], before[sub] - 3.5)
    assert hub in t.children[short] and hub not in t.children[0]
    t.check_consistency()
