"""The search tree: node data in growing numpy arrays, child lists in Python lists.

Node ``i`` has a latent ``states[i]``, a ``parent[i]`` (-1 for the root), the ``action[i]``
that leads from its parent to it, the ``kind[i]`` of that edge, its cost (``edge_length``:
the latent length of its steps, plus the step cost per step when ``ElastCfg.step_cost`` is
set) and the cost-to-come (the sum of those from the root), and the ``duration[i]``
of that edge in model steps: a held expansion (``ElastCfg.max_duration`` > 1) is one edge of
several steps, whose intermediate latents are kept in ``via[i]``. Children are kept in
Python lists (``children``), so re-parenting is O(degree) and a cost change reaches every
descendant in O(subtree).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

__all__ = ["EdgeKind", "Tree", "TreeSnapshot"]


class EdgeKind(IntEnum):
    """How the edge into a node (or between two path states) was made."""

    ROOT = 0  # the root has no incoming edge
    PROPAGATED = 1  # sampled action, propagated with the ensemble mean: replays exactly
    REWIRED = 2  # made by choose-parent or rewiring: the policy's proposal, never propagated
    GOAL = 3  # the last edge of an exact path, node -> z_goal: the policy's proposal


@dataclass(frozen=True)
class TreeSnapshot:
    """Copies of the tree's arrays (N nodes). Index 0 is the root.

    Attributes:
        states: (N, D) float32 latents.
        parent: (N,) int32, -1 for the root.
        cost: (N,) float64 cost-to-come.
        action: (N, A) float32 action of the edge parent -> node (zeros at the root).
        kind: (N,) int8 EdgeKind of that edge.
        edge_length: (N,) float64 latent length of that edge.
        neighbour_count: (N,) int32 tree nodes within r_neigh, the node itself included
            (the sparse-selection weight is its inverse).
        duration: (N,) int16 model steps of that edge (1 at the root and for one-step
            edges).
    """

    states: np.ndarray
    parent: np.ndarray
    cost: np.ndarray
    action: np.ndarray
    kind: np.ndarray
    edge_length: np.ndarray
    neighbour_count: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    duration: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))

    @property
    def n_nodes(self) -> int:
        return int(self.states.shape[0])

    def path_to(self, node: int) -> np.ndarray:
        """Node indices from the root to ``node``."""
        out = [node]
        while self.parent[out[-1]] >= 0:
            out.append(int(self.parent[out[-1]]))
        return np.asarray(out[::-1], np.int64)


class Tree:
    """Array-backed tree with capacity doubling.

    Node data live in numpy arrays (``states``, ``action``, ``parent``, ``kind``, ``cost``,
    ``edge_length``); the child lists are Python lists (``children[i]``): re-parenting and
    walking a subtree are scalar work, and Python list operations cost a fraction of numpy
    scalar indexing.

    Args:
        dim: latent dimension D; action_dim: A; capacity: initial number of node slots.
    """

    _FIELDS = ("states", "action", "parent", "kind", "cost", "edge_length", "duration")

    def __init__(self, dim: int, action_dim: int, capacity: int = 1024):
        self.dim, self.action_dim = dim, action_dim
        self.n = 0
        cap = max(int(capacity), 16)
        self.states = np.zeros((cap, dim), np.float32)
        self.action = np.zeros((cap, action_dim), np.float32)
        self.parent = np.full(cap, -1, np.int32)
        self.kind = np.zeros(cap, np.int8)
        self.cost = np.zeros(cap, np.float64)
        self.edge_length = np.zeros(cap, np.float64)
        self.duration = np.ones(cap, np.int16)
        # node -> (duration - 1, D) latents between its parent and it (held edges only)
        self.via: dict[int, np.ndarray] = {}
        self.children: list[list[int]] = []

    @property
    def capacity(self) -> int:
        return self.states.shape[0]

    def reserve(self, n_total: int) -> None:
        """Make room for ``n_total`` nodes (doubling, so appends are amortised O(1))."""
        if n_total <= self.states.shape[0]:
            return
        cap = self.capacity
        while cap < n_total:
            cap *= 2
        for name in self._FIELDS:
            old = getattr(self, name)
            fill = {"parent": -1, "duration": 1}.get(name, 0)
            new = np.full((cap,) + old.shape[1:], fill, old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)

    def add_root(self, z: np.ndarray) -> int:
        if self.n:
            raise RuntimeError("the tree already has a root")
        self.reserve(1)
        self.states[0] = z
        self.kind[0] = EdgeKind.ROOT
        self.children.append([])
        self.n = 1
        return 0

    def add(self, z: np.ndarray, parent: int, action: np.ndarray, kind: int,
            edge_length: float, via: np.ndarray | None = None) -> int:
        """Append a node under ``parent``; returns its index. ``via``: the (k, D) latents
        between parent and node of a held edge of k + 1 steps (None: one step)."""
        i = self.n
        if i >= self.states.shape[0]:
            self.reserve(i + 1)
        self.states[i] = z
        self.action[i] = action
        self.kind[i] = kind
        self.edge_length[i] = edge_length
        self.cost[i] = self.cost[parent] + edge_length
        self.parent[i] = parent
        self._set_via(i, via)
        self.children[parent].append(i)
        self.children.append([])
        self.n = i + 1
        return i

    def _set_via(self, i: int, via: np.ndarray | None) -> None:
        if via is None or len(via) == 0:
            self.duration[i] = 1
            self.via.pop(i, None)
        else:
            self.duration[i] = len(via) + 1
            self.via[i] = via

    def add_many(self, z: np.ndarray, parents: np.ndarray, actions: np.ndarray, kind: int,
                 edge_length: np.ndarray, via: list[np.ndarray | None] | None = None) -> None:
        """Append K nodes at once; every parent must already be in the tree. ``via``: per
        node, as in ``add`` (None: every edge one step)."""
        k = z.shape[0]
        i0 = self.n
        self.reserve(i0 + k)
        sl = slice(i0, i0 + k)
        self.states[sl] = z
        self.action[sl] = actions
        self.kind[sl] = kind
        self.edge_length[sl] = edge_length
        self.cost[sl] = self.cost[parents] + edge_length
        self.parent[sl] = parents
        if via is not None:
            for i, v in enumerate(via, start=i0):
                self._set_via(i, v)
        ch = self.children
        for i, p in enumerate(parents.tolist(), start=i0):
            ch[p].append(i)
            ch.append([])
        self.n = i0 + k

    def reparent(self, i: int, new_parent: int, action: np.ndarray, edge_length: float) -> float:
        """Make ``new_parent`` the parent of ``i`` through a REWIRED edge.

        The caller guarantees the new cost is lower (so ``i`` cannot be an ancestor of
        ``new_parent``: its descendants all cost more than it). Every descendant's cost drops
        by the same amount. Returns that amount.
        """
        cost = self.cost
        new_cost = cost[new_parent] + edge_length
        delta = float(cost[i] - new_cost)
        ch = self.children
        ch[int(self.parent[i])].remove(i)
        ch[new_parent].append(i)
        self.parent[i] = new_parent
        self.action[i] = action
        self.kind[i] = EdgeKind.REWIRED
        self.edge_length[i] = edge_length
        self._set_via(i, None)
        cost[i] = new_cost
        self._shift_subtree_cost(i, delta)
        return delta

    def _shift_subtree_cost(self, i: int, delta: float) -> None:
        ch = self.children
        if not ch[i]:
            return
        desc = ch[i][:]
        for c in desc:  # breadth-first: the loop also visits what it appends
            kids = ch[c]
            if kids:
                desc += kids
        if len(desc) < 8:
            cost = self.cost
            for c in desc:
                cost[c] -= delta
        else:
            idx = np.array(desc, np.int64)
            self.cost[idx] -= delta

    def path_to(self, node: int) -> np.ndarray:
        """Node indices from the root to ``node``."""
        parent = self.parent
        out = [int(node)]
        while parent[out[-1]] >= 0:
            out.append(int(parent[out[-1]]))
            if len(out) > self.n:
                raise RuntimeError("the tree has a cycle (a bug): path longer than the tree")
        return np.asarray(out[::-1], np.int64)

    def edge_steps(self, path: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A root-to-node ``path`` step by step: (L, D) latents, (L-1, A) actions and
        (L-1,) edge kinds, a held edge of k steps listed as its k steps."""
        nodes = path[1:].tolist()
        if not any(i in self.via for i in nodes):
            return (self.states[path], self.action[path[1:]], self.kind[path[1:]])
        lat, act, kind = [self.states[path[:1]]], [], []
        for i in nodes:
            v = self.via.get(i)
            k = 1 if v is None else len(v) + 1
            if v is not None:
                lat.append(v)
            lat.append(self.states[i:i + 1])
            act.append(np.repeat(self.action[i:i + 1], k, 0))
            kind.append(np.full(k, self.kind[i], np.int8))
        return np.vstack(lat), np.vstack(act), np.concatenate(kind)

    def subtree(self, i: int) -> np.ndarray:
        """Indices of ``i`` and all its descendants."""
        out, stack = [], [int(i)]
        ch = self.children
        while stack:
            u = stack.pop()
            out.append(u)
            stack.extend(ch[u])
        return np.asarray(out, np.int64)

    def check_consistency(self, atol: float = 1e-6) -> None:
        """Assert the invariants (tests and debugging): parents precede nothing cyclic,
        costs equal parent cost plus edge length, child lists match parents."""
        n = self.n
        par = self.parent[:n]
        assert par[0] == -1 and np.all(par[1:] >= 0) and np.all(par[1:] < n)
        expect = self.cost[np.maximum(par, 0)] + self.edge_length[:n]
        expect[0] = 0.0
        assert np.allclose(self.cost[:n], expect, atol=atol), "cost != parent cost + edge"
        assert len(self.children) == n, "one child list per node"
        held = np.flatnonzero(self.duration[:n] > 1)
        assert set(held.tolist()) == set(self.via), "duration > 1 exactly where via is set"
        for i in held.tolist():
            assert len(self.via[i]) == self.duration[i] - 1, "via has duration - 1 latents"
            assert self.kind[i] == EdgeKind.PROPAGATED, "only propagated edges are held"
        for u in range(n):
            for c in self.children[u]:
                assert par[c] == u, "a child list disagrees with parent[]"
        seen = np.zeros(n, bool)
        for u in self.subtree(0):
            assert not seen[u], "node reached twice: the child lists are broken"
            seen[u] = True
        assert seen.all(), "some nodes are not reachable from the root"

    def snapshot(self, neighbour_count: np.ndarray | None = None) -> TreeSnapshot:
        n = self.n
        return TreeSnapshot(
            states=self.states[:n].copy(), parent=self.parent[:n].copy(),
            cost=self.cost[:n].copy(), action=self.action[:n].copy(),
            kind=self.kind[:n].copy(), edge_length=self.edge_length[:n].copy(),
            duration=self.duration[:n].copy(),
            neighbour_count=(np.zeros(n, np.int32) if neighbour_count is None
                             else np.asarray(neighbour_count[:n], np.int32).copy()))
