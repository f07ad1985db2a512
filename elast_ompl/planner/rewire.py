"""Choose-parent and rewiring (docs/METHOD.md section 4 step 4), batched around the model calls.

For a batch of K new nodes the work splits in three:

1. ``screen_edges`` (vectorised): from the neighbour pairs of the batch keep the edges
   that could lower a cost, judged with the costs from before the batch. A parent
   candidate j -> k must beat k's propagated parent; a rewire candidate k -> j must beat
   j's cost even with k at its lowest conceivable cost (its best candidate, validity aside).
2. One batched edge-validity call for all screened edges (``TransitionChecker.check_edges``).
3. ``choose_parent`` and ``rewire`` (sequential, exact, per node in insertion order): with
   the current costs and the valid edges only. Edge cost is latent Euclidean distance.
   Rewiring shifts the cost of the whole subtree (``Tree.reparent``).

A strict improvement is required (by ``eps``), which also rules out cycles: a node's
descendants always cost more than it, so it can never become their child.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from elast_ompl.planner.tree import EdgeKind, Tree

__all__ = ["EdgeScreen", "choose_parent", "rewire", "screen_edges", "screen_masks"]


@dataclass
class EdgeScreen:
    """Screened candidate edges of one batch.

    Pairs are (k, j, d): new node k (batch-local), neighbour node j (tree index; new nodes
    have their final index), distance d.

    Attributes:
        cp: (E,) bool mask of pairs whose edge j -> k may become k's parent edge.
        rw: (E,) bool mask of pairs whose edge k -> j may rewire j under k.
    """

    cp: np.ndarray
    rw: np.ndarray


def screen_edges(cost: np.ndarray, n0: int, init_cost: np.ndarray, exp_parent: np.ndarray,
                 pair_k: np.ndarray, pair_j: np.ndarray, pair_d: np.ndarray, eps: float
                 ) -> EdgeScreen:
    """Step 1 above.

    Args:
        cost: the tree's cost-to-come array (nodes < n0 exist before the batch).
        init_cost: (K,) cost of each new node through its propagated parent.
        exp_parent: (K,) the node each new node was propagated from.
        pair_k, pair_j, pair_d: (E,) neighbour pairs; j >= n0 are new nodes of the batch
            inserted before k (j = n0 + k' with k' < k).
    """
    cp, rw = screen_masks(cost, n0, init_cost, exp_parent, pair_k, pair_j, pair_d, eps)
    return EdgeScreen(cp=cp, rw=rw)


def screen_masks(cost: np.ndarray, n0: int, init_cost: np.ndarray, exp_parent: np.ndarray,
                 pair_k: np.ndarray, pair_j: np.ndarray, pair_d: np.ndarray, eps: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``screen_edges`` as a (cp, rw) tuple of masks (the planner's hot path)."""
    # cost of j: the tree's for old nodes, the propagated one for new nodes (j = n0 + k')
    c_j = np.concatenate((cost[:n0], init_cost)).take(pair_j)
    via_j = c_j + pair_d
    cp = (pair_j != exp_parent.take(pair_k)) & (via_j < init_cost.take(pair_k) - eps)
    lowest = init_cost.copy()
    np.minimum.at(lowest, pair_k, via_j)
    rw = lowest.take(pair_k) + pair_d < c_j - eps
    return cp, rw


def choose_parent(tree: Tree, parent: int, edge_len: float, action: np.ndarray,
                  cand_j: list[int], cand_d: list[float], cand_action: np.ndarray,
                  eps: float) -> tuple[int, float, np.ndarray, int]:
    """Pick the lowest cost-to-come parent among the propagated one and the valid candidates.

    Args:
        parent, edge_len, action: the propagated parent edge (always valid).
        cand_j, cand_d: valid candidate parents and their distances to the new node.
        cand_action: (len(cand_j), A) the policy's action for each candidate edge.

    Returns:
        (parent, edge length, action, EdgeKind) of the chosen edge.
    """
    cost = tree.cost
    best = cost[parent] + edge_len
    choice = -1
    for idx, (j, d) in enumerate(zip(cand_j, cand_d)):
        c = cost[j] + d
        if c < best - eps:
            best, choice = c, idx
    if choice < 0:
        return parent, edge_len, action, EdgeKind.PROPAGATED
    return cand_j[choice], cand_d[choice], cand_action[choice], EdgeKind.REWIRED


def rewire(tree: Tree, i: int, cand_j: list[int], cand_d: list[float],
           cand_action: np.ndarray, eps: float) -> int:
    """Re-parent each valid candidate j under the new node i when that lowers j's cost.

    Returns the number of re-parentings.
    """
    cost = tree.cost
    n = 0
    for idx, (j, d) in enumerate(zip(cand_j, cand_d)):
        if cost[i] + d < cost[j] - eps:
            tree.reparent(j, i, cand_action[idx], d)
            n += 1
    return n
