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
        np.add.at(self.count, pair_a, 1)
        np.add.at(self.count, pair_b, 1)
        d = (np.linalg.norm(states - self.z_goal, axis=1) if goal_dist is None
             else np.asarray(goal_dist, np.float64))
        self.goal_dist[lo:hi] = d
        j = int(np.argmin(d))
        if d[j] < self.closest_dist:
            self.closest, self.closest_dist = lo + j, float(d[j])
        self.n = hi

    def select(self, rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``k`` nodes from the current tree; returns (nodes (k,) int64, modes (k,) int8)."""
        u = rng.random(k)
        modes = (u >= self.cum[0]).astype(np.int8) + (u >= self.cum[1])
        nodes = np.empty(k, np.int64)
        m_u, m_s, m_g = modes == UNIFORM, modes == SPARSE, modes == GOAL
        nu, ns = int(m_u.sum()), int(m_s.sum())
        if nu:
            nodes[m_u] = rng.integers(0, self.n, nu)
        if ns:
            w = np.cumsum(1.0 / self.count[: self.n])
            nodes[m_s] = np.minimum(np.searchsorted(w, rng.random(ns) * w[-1], side="right"),
                                    self.n - 1)
        nodes[m_g] = self.closest
        self.mode_counts += np.bincount(modes, minlength=3)
        return nodes, modes
