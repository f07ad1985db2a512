"""Node selection for expansion (appendix A.1.2): uniform, sparse, or the goal-closest node.

* uniform (p_uniform): every node equally likely;
* sparse (p_sparse): weight 1 / neighbour_count, where neighbour_count is the number of tree
  nodes within r_neigh, the node itself included. It is maintained incrementally: inserting
  a node adds one to each of its neighbours;
* goal (p_goal): the node closest to z_goal (Euclidean), maintained incrementally.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GOAL", "SPARSE", "UNIFORM", "NodeSelector"]

UNIFORM, SPARSE, GOAL = 0, 1, 2


class NodeSelector:
    """Selection state that grows with the tree.

    Args:
        z_goal: (D,) target latent; p_uniform, p_sparse, p_goal: mode probabilities.
    """

    def __init__(self, z_goal: np.ndarray, p_uniform: float, p_sparse: float, p_goal: float,
                 capacity: int = 1024):
        self.z_goal = np.asarray(z_goal, np.float32)
        total = p_uniform + p_sparse + p_goal
        self.cum = np.array([p_uniform, p_uniform + p_sparse]) / total
        self.count = np.zeros(max(capacity, 16), np.int32)
        self.goal_dist = np.full(max(capacity, 16), np.inf, np.float64)
        self.n = 0
        self.closest = -1  # node closest to z_goal
        self.closest_dist = np.inf
        self.mode_counts = np.zeros(3, np.int64)  # how often each mode was drawn

    def _reserve(self, n_total: int) -> None:
        if n_total <= self.count.shape[0]:
            return
        cap = self.count.shape[0]
        while cap < n_total:
            cap *= 2
        count = np.zeros(cap, np.int32)
        count[: self.n] = self.count[: self.n]
        gd = np.full(cap, np.inf)
        gd[: self.n] = self.goal_dist[: self.n]
        self.count, self.goal_dist = count, gd

    def add_nodes(self, states: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray,
                  goal_dist: np.ndarray | None = None) -> None:
        """Register nodes ``self.n .. self.n + len(states) - 1``.

        Args:
            states: (K, D) latents of the new nodes.
            pair_a, pair_b: node indices of every new neighbour pair (within r_neigh) that
                involves a new node, each unordered pair once.
            goal_dist: (K,) their distances to z_goal, if already computed.
        """
        k = states.shape[0]
        if k == 0:
            return
        lo, hi = self.n, self.n + k
        self._reserve(hi)
        self.count[lo:hi] = 1
        if pair_a.size:
            np.add.at(self.count, np.concatenate((pair_a, pair_b)), 1)
        d = (np.linalg.norm(states - self.z_goal, axis=1) if goal_dist is None
             else np.asarray(goal_dist, np.float64))
        self.goal_dist[lo:hi] = d
        j = int(d.argmin())
        if d[j] < self.closest_dist:
            self.closest, self.closest_dist = lo + j, float(d[j])
        self.n = hi

    def select(self, rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``k`` nodes from the current tree; returns (nodes (k,) int64, modes (k,) int8).

        Random stream: ``rng.random(k)`` for the modes, then ``rng.integers`` for the
        uniform draws and ``rng.random`` for the sparse ones.
        """
        nodes, modes = self._draw(rng, k)
        return nodes, modes.astype(np.int8)

    def select_nodes(self, rng: np.random.Generator, k: int) -> np.ndarray:
        """``select`` without the modes (the same draws)."""
        return self._draw(rng, k)[0]

    def _draw(self, rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
        u = rng.random(k)
        modes = self.cum.searchsorted(u, side="right")  # 0 uniform, 1 sparse, 2 goal
        counts = np.bincount(modes, minlength=3)
        self.mode_counts += counts
        nu, ns, ng = counts.tolist()
        n = self.n
        if nu == k:
            return rng.integers(0, n, nu), modes
        parts = []  # the draws of each mode, in mode order
        if nu:
            parts.append(rng.integers(0, n, nu))
        if ns:
            w = (1.0 / self.count[:n]).cumsum()
            pick = w.searchsorted(rng.random(ns) * w[-1], side="right")
            parts.append(np.minimum(pick, n - 1, out=pick))
        if ng:
            goal = np.empty(ng, np.int64)
            goal.fill(self.closest)
            parts.append(goal)
        nodes = np.empty(k, np.int64)
        # the positions of mode 0, then 1, then 2, each ascending: nodes[modes == m] = ...
        nodes[modes.argsort(kind="stable")] = np.concatenate(parts)
        return nodes, modes
