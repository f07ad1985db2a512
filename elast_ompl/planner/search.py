"""ELAST's search in pure numpy: ``plan(model, z_start, z_goal, cfg)`` and ``ElastSearch``.

This is the algorithm (docs/METHOD.md section 4); the ``ob.Planner`` in ``elast.py`` only moves
states across the OMPL boundary around it. One iteration of the paper's loop

    select a node -> sample an action -> propagate with the ensemble mean -> reject
    (density, variance) -> discard within r_discard -> insert -> choose parent -> rewire

runs here for ``batch_size`` candidates at a time (``step``):

1. ``select_node``: B nodes from the tree as it was before the batch;
2. ``sample_actions`` (uniform, or the learned proposal: ``planner/actions.py``), then
   ``expand``: one ``predict`` call; bounds and variance tests (free with the prediction).
   With held expansions (``ElastCfg.max_duration`` > 1) ``expand_held`` holds each action
   for its drawn number of steps, one ``predict`` call per step, and the density test of
   step 4 scores every step of a hold;
3. ``discard_close``: one index call against the tree (``RadiusIndex.query_discard``):
   candidates within r_discard of a node are dropped, and only the others (about 1 in 8
   on BlockS) get their neighbour lists within r_neigh;
4. ``reject_improbable``: one ``log_density`` call, for the survivors only (a candidate
   that is discarded anyway is never scored, which saves most of the density calls: the
   outcome is the same, only ``n_rejected_density`` then counts the would-be insertions);
5. ``discard_within_batch``: r_discard among the batch's survivors, earlier ones first;
6. ``insert``: one edge-validity call for all screened choose-parent, rewire and goal
   edges of the batch, then sequential, exact insertion with choose-parent and rewiring.

See ``ElastCfg.batch_size`` for what batching changes against one-at-a-time ELAST.
Deterministic: the same model, seed and number of completed iterations give the same plan.

Speed (docs/SPEED.md): a batch costs a few hundred numpy calls in all, so the code avoids
small calls where it can (``take`` rather than fancy indexing, flat ``nonzero``, the C
einsum, Python lists for the per-node loop, the new nodes' rows of ``tree.states`` as the
edge batch's source). Neighbour pairs are sorted by (new node, tree node).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np

from elast_ompl.planner.actions import ProposalControls
from elast_ompl.planner.cfg import ElastCfg, resolve_goal_radius
from elast_ompl.planner.neighbors import RadiusIndex, c_einsum, nonzero2
from elast_ompl.planner.result import PlanResult, PlanStatus
from elast_ompl.planner.rewire import choose_parent, rewire, screen_masks
from elast_ompl.planner.selection import NodeSelector
from elast_ompl.planner.transitions import (
    REJECT_BOUNDS,
    REJECT_DENSITY,
    REJECT_INVALID,
    REJECT_VARIANCE,
    StateValidity,
    TransitionChecker,
)
from elast_ompl.planner.tree import EdgeKind, Tree
from elast_ompl.protocols import LatentModel

__all__ = ["ElastSearch", "Termination", "plan"]

log = logging.getLogger(__name__)

# A termination condition: a callable returning True to stop (an ompl PlannerTermination-
# Condition is one), a time limit in seconds, or None (run all n_iter iterations).
Termination = Callable[[], bool] | float | None

# Latents closer than this are the same state (start == goal gives a trivial plan).
SAME_STATE_ATOL = 1e-6


def as_latent(name: str, z: np.ndarray, dim: int) -> np.ndarray:
    arr = np.asarray(z, dtype=np.float32)
    if arr.shape != (dim,):
        raise ValueError(f"{name} must be a ({dim},) latent vector, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf: {arr}")
    return arr


def _as_stop(ptc: Termination) -> Callable[[], bool]:
    if ptc is None:
        return lambda: False
    if isinstance(ptc, (int, float)):
        deadline = time.perf_counter() + float(ptc)
        return lambda: time.perf_counter() >= deadline
    if not callable(ptc):
        raise TypeError(f"ptc must be a callable, a time limit in seconds or None, got {ptc!r}")
    return ptc


_E = np.zeros(0, np.int64)
_NO_PAIRS = (_E, _E, np.zeros(0, np.float32))
_NO_EDGES = (np.zeros(0, bool), np.zeros((0, 0), np.float32))


def _keep_rows(cand: np.ndarray, pairs: tuple[np.ndarray, np.ndarray, np.ndarray],
               keep: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Keep the candidates where ``keep``; renumber the rows of their neighbour pairs."""
    if keep.all():
        return cand, pairs
    row = np.cumsum(keep) - 1
    owner, ids, dist = pairs
    m = keep.take(owner).nonzero()[0]
    return cand.take(keep.nonzero()[0]), (row.take(owner.take(m)), ids.take(m), dist.take(m))


class ElastSearch:
    """One ELAST query: the tree and the per-step helpers.

    Args:
        model: a LatentModel bound to its context.
        z_start, z_goal: (D,) latents.
        cfg: ElastCfg (None: the defaults).
        goal_radius: overrides ``cfg.goal_radius`` (the OMPL adapter passes the goal's
            threshold); None falls back to cfg, then to r_neigh.
        validity: the user's state and motion checks on top of the learned ones
            (``TransitionChecker``); None: the learned ones only.
    """

    def __init__(self, model: LatentModel, z_start: np.ndarray, z_goal: np.ndarray,
                 cfg: ElastCfg | None = None, goal_radius: float | None = None,
                 validity: StateValidity | None = None):
        self.cfg = cfg = cfg if cfg is not None else ElastCfg()
        self.checker = TransitionChecker(model, cfg, validity)
        ck = self.checker
        self.dim, self.action_dim = ck.dim, ck.action_dim
        self.z_start = as_latent("z_start", z_start, self.dim)
        self.z_goal = as_latent("z_goal", z_goal, self.dim)
        d_avg = float(ck.cal.d_avg)
        if not d_avg > 0:
            raise ValueError(f"the model's calibration has d_avg = {d_avg}; it must be > 0")
        self.r_neigh = cfg.r_neigh_scale * d_avg
        self.r_discard = cfg.r_discard_scale * d_avg
        # what one model step adds to an edge's cost, on top of its latent length
        self.step_pen = float(cfg.step_cost) * d_avg
        self.goal_radius = resolve_goal_radius(
            goal_radius if goal_radius is not None else cfg.goal_radius, d_avg, cfg.r_neigh_scale)
        self.eps = 1e-7 * self.r_neigh  # a cost must drop by more than this to count
        self.rng = np.random.default_rng(cfg.seed)
        # held expansions: each holds its action for a duration in [min, max] model steps
        self.min_duration, self.max_duration = int(cfg.min_duration), int(cfg.max_duration)
        self.held = self.max_duration > 1
        self._chain = np.zeros((1, 0, self.dim), np.float32)  # the last batch's held steps
        self._dur = _E
        self._chain_len = np.zeros(0, np.float64)
        # rng.uniform(low, high) is low + (high - low) * rng.random(): the same stream and
        # values, without uniform's per-call broadcasting overhead
        self._act_low = ck.action_low.astype(np.float64)
        self._act_range = ck.action_high.astype(np.float64) - self._act_low
        # the learned action proposal (None: the paper's uniform actions)
        self.controls = ProposalControls.for_cfg(model, cfg, self.z_goal)
        cap = min(int(cfg.n_iter) + 1, 4096)
        self.tree = Tree(self.dim, self.action_dim, capacity=cap)
        self.selector = NodeSelector(self.z_goal, cfg.p_uniform, cfg.p_sparse, cfg.p_goal, cap)
        self.index = RadiusIndex(cell=self.r_neigh, proj_dims=cfg.index_dims, seed=cfg.seed)
        self._strict_lower = np.tri(cfg.batch_size, k=-1, dtype=bool)
        self.n_iter_done = 0
        self.n_rejected = {REJECT_BOUNDS: 0, REJECT_DENSITY: 0, REJECT_VARIANCE: 0,
                           REJECT_INVALID: 0}
        self.n_discarded = 0
        self.n_rewired = 0
        self.n_edge_checks = 0
        # valid goal connections: node index, edge length to z_goal, policy action
        self.goal_nodes: list[int] = []
        self.goal_len: list[float] = []
        self.goal_action: list[np.ndarray] = []
        self._goal_arr = _E  # goal_nodes and goal_len as arrays (best_goal, every batch)
        self._goal_len_arr = np.zeros(0, np.float64)
        self.lower_bound = float(np.linalg.norm(self.z_goal - self.z_start))
        self.trivial = self.lower_bound <= SAME_STATE_ATOL
        self.time_s = 0.0
        root = self.tree.add_root(self.z_start)
        self.selector.add_nodes(self.z_start[None], np.zeros(0, np.int64), np.zeros(0, np.int64),
                                np.array([self.lower_bound]))
        self.index.add(self.tree.states, self.tree.n)
        if not self.trivial:
            self.connect_goal(np.array([root]))

    # --- the loop -------------------------------------------------------------------
    def run(self, ptc: Termination = None) -> PlanResult:
        """Expand until n_iter candidates are done, ``ptc`` fires, or the path is optimal."""
        stop = _as_stop(ptc)
        t0 = time.perf_counter()
        while (not self.trivial and self.n_iter_done < self.cfg.n_iter and not self.optimal()
               and not stop()):
            b = min(self.cfg.batch_size, self.cfg.n_iter - self.n_iter_done)
            self.step(b)
        self.time_s += time.perf_counter() - t0
        return self.result()

    def step(self, b: int) -> None:
        """One batch of ``b`` candidate expansions."""
        n0 = self.tree.n
        parents = self.select_node(b)
        actions = self.sample_actions(parents)
        if self.held:
            z_new, ok = self.expand_held(parents, actions, self.sample_durations(b))
        else:
            z_new, ok = self.expand(parents, actions)
        self.n_iter_done += b
        cand, near = self.discard_close(z_new, ok)
        cand, near = self.reject_improbable(parents, z_new, cand, near)
        kept, pairs = self.discard_within_batch(z_new, cand, near)
        if kept.size == 0:
            return
        lengths = via = None
        if self.held:  # a hold's cost: its steps' latent lengths and their step cost
            dur = self._dur.take(kept)
            lengths = self._chain_len.take(kept) + self.step_pen * dur
            chain = self._chain
            via = [chain[1:d, c].copy() if d > 1 else None
                   for c, d in zip(kept.tolist(), dur.tolist())]
        self.insert(n0, z_new.take(kept, 0), parents.take(kept), actions.take(kept, 0), pairs,
                    lengths=lengths, via=via)
        self.index.add(self.tree.states, self.tree.n)

    # --- one helper per step of the method --------------------------------------------
    def select_node(self, b: int) -> np.ndarray:
        """Step 1: b nodes by the uniform / sparse / goal-closest mixture."""
        return self.selector.select_nodes(self.rng, b)

    def sample_actions(self, parents: np.ndarray) -> np.ndarray:
        """Step 2a: one action per selected node, uniform in the action box (the paper's)
        or from the learned proposal mixed with uniform draws (``cfg.action_sampler``)."""
        if self.controls is None:
            u = self.rng.random((parents.shape[0], self.action_dim))  # = rng.uniform(...)
            return (self._act_low + self._act_range * u).astype(np.float32)
        noise = self.rng.random((parents.shape[0], self.controls.dim))
        return self.controls.actions(self.tree.states.take(parents, 0), noise)

    def expand(self, parents: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steps 2-3a: propagate with the ensemble mean; reject out-of-bounds and
        high-variance successors (both come free with the prediction)."""
        exp = self.checker.propagate(self.tree.states.take(parents, 0), actions)
        ok = exp.valid
        if np.count_nonzero(ok) < ok.size:
            counts = np.bincount(exp.reason, minlength=4).tolist()
            self.n_rejected[REJECT_BOUNDS] += counts[REJECT_BOUNDS]
            self.n_rejected[REJECT_VARIANCE] += counts[REJECT_VARIANCE]
        return exp.z_next, ok

    def sample_durations(self, b: int) -> np.ndarray:
        """Step 2a of a held expansion: b durations uniform in [min, max] model steps (no
        draw when the two are equal)."""
        if self.min_duration == self.max_duration:
            return np.full(b, self.max_duration, np.int64)
        return self.rng.integers(self.min_duration, self.max_duration + 1, b)

    def expand_held(self, parents: np.ndarray, actions: np.ndarray, dur: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Steps 2-3a for held expansions: hold each action for ``dur`` steps of the ensemble
        mean; a hold is rejected at its first step out of bounds or above the variance
        threshold. Keeps the steps (``_chain``: (max + 1, B, D), a finished hold's last state
        copied forward), the durations and the holds' latent lengths for the density test
        and insertion."""
        ck = self.checker
        z0 = self.tree.states.take(parents, 0)
        b, dmax = z0.shape[0], int(dur.max())
        chain = np.empty((dmax + 1, b, self.dim), np.float32)
        chain[0] = z0
        ok = np.ones(b, bool)
        length = np.zeros(b, np.float64)
        for s in range(dmax):
            chain[s + 1] = chain[s]
            live = np.flatnonzero(ok & (dur > s))
            if live.size == 0:  # every longer hold failed: the finished ones stay put
                chain[s + 2:] = chain[s + 1]
                break
            exp = ck.propagate(chain[s].take(live, 0), actions.take(live, 0))
            good = exp.valid
            if np.count_nonzero(good) < good.size:
                counts = np.bincount(exp.reason, minlength=4).tolist()
                self.n_rejected[REJECT_BOUNDS] += counts[REJECT_BOUNDS]
                self.n_rejected[REJECT_VARIANCE] += counts[REJECT_VARIANCE]
                ok[live[~good]] = False
            diff = exp.z_next - chain[s].take(live, 0)
            length[live] += np.sqrt(c_einsum("ij,ij->i", diff, diff), dtype=np.float64)
            chain[s + 1, live] = exp.z_next
        self._chain, self._dur, self._chain_len = chain, dur, length
        return chain[dur, np.arange(b)], ok

    def discard_close(self, z_new: np.ndarray, ok: np.ndarray
                      ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Step 3b against the tree: drop candidates within r_discard of a tree node.

        Returns:
            cand: batch positions of the survivors.
            near: their tree neighbours within r_neigh as (row into cand, node, distance),
                sorted by row.
        """
        cand = ok.nonzero()[0]
        if cand.size == 0:
            return cand, _NO_PAIRS
        # one index call: which candidates lie within r_discard of a node, and the
        # neighbours within r_neigh of the others only (most candidates are discarded)
        q = z_new if cand.size == z_new.shape[0] else z_new.take(cand, 0)
        rest, owner, ids, dist = self.index.query_discard(
            self.tree.states, q, self.r_discard, self.r_neigh)
        self.n_discarded += cand.size - rest.size
        return cand.take(rest), (owner, ids, dist)

    def reject_improbable(self, parents: np.ndarray, z_new: np.ndarray, cand: np.ndarray,
                          near: tuple[np.ndarray, np.ndarray, np.ndarray]
                          ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Step 3a's density test, run only on the candidates that survived r_discard (a
        discarded candidate is never inserted, so scoring it would be wasted model time).
        ``n_rejected_density`` therefore counts only candidates that would have been
        inserted."""
        if cand.size == 0:
            return cand, near
        if self.held:  # every step of every hold: one call, then all steps must pass
            dur = self._dur.take(cand)
            step, row = (np.arange(int(dur.max()))[:, None] < dur[None, :]).nonzero()
            at = cand.take(row)
            z_from, z_to = self._chain[step, at], self._chain[step + 1, at]
        else:
            row = None
            z_from, z_to = self.tree.states.take(parents.take(cand), 0), z_new.take(cand, 0)
        ok = self.checker.density_ok(z_from, z_to)
        if row is not None:
            bad = np.zeros(cand.size, bool)
            bad[row.take(np.flatnonzero(~ok))] = True
            ok = ~bad
            keep_pair = ok.take(row)
        n_bad = cand.size - np.count_nonzero(ok)
        self.n_rejected[REJECT_DENSITY] += n_bad
        if self.checker.validity is not None:  # the user's checks, on what is left
            if row is None:
                live = np.flatnonzero(ok)
                user = self.checker.user_ok(z_from[live], z_to[live])
                ok[live[~user]] = False
                self.n_rejected[REJECT_INVALID] += int(np.count_nonzero(~user))
            else:
                live = np.flatnonzero(keep_pair)
                user = self.checker.user_ok(z_from[live], z_to[live])
                bad_rows = np.unique(row.take(live[~user]))
                ok[bad_rows] = False
                self.n_rejected[REJECT_INVALID] += int(bad_rows.size)
            n_bad = cand.size - np.count_nonzero(ok)
        if n_bad == 0:
            return cand, near
        return _keep_rows(cand, near, ok)

    def discard_within_batch(self, z_new: np.ndarray, cand: np.ndarray,
                             near: tuple[np.ndarray, np.ndarray, np.ndarray]
                             ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Step 3b within the batch: a candidate within r_discard of one kept earlier in the
        batch is dropped, as if the batch were inserted one candidate at a time.

        Returns:
            kept: batch positions of the new nodes, in insertion order.
            pairs: (k, j, d) neighbour pairs within r_neigh, sorted by k: k indexes
                ``kept``, j is a tree index (the k-th new node gets index n0 + k; new nodes
                appear as j only for k' > k, so each pair is listed once).
        """
        s = cand.size
        if s <= 1:  # no pair within the batch
            return cand, (near if s else _NO_PAIRS)
        n0 = self.tree.n
        zs = z_new.take(cand, 0).astype(np.float64)
        if s <= 32:  # squared distances in float64 from the differences (s*s*D values)
            diff = zs[:, None, :] - zs[None, :, :]
            d2 = c_einsum("ijk,ijk->ij", diff, diff)
        else:  # expanded, centred so that it stays precise; small: single-threaded BLAS
            zs -= np.add.reduce(zs, axis=0) / s
            sq = c_einsum("ij,ij->i", zs, zs)
            d2 = sq[:, None] + sq[None, :] - 2.0 * (zs @ zs.T)
        low = self._strict_lower[:s, :s]
        ci, cj = nonzero2((d2 < self.r_discard ** 2) & low)
        if ci.size:
            # row-major pairs (i, j < i): candidate i goes if an earlier kept j is close
            keep_l = [True] * s
            for i, j in zip(ci.tolist(), cj.tolist()):
                if keep_l[i] and keep_l[j]:
                    keep_l[i] = False
            n_keep = sum(keep_l)
            if n_keep < s:
                keep = np.array(keep_l)
                self.n_discarded += s - n_keep
                cand, near = _keep_rows(cand, near, keep)
                kept = keep.nonzero()[0]
                d2 = d2.take(kept, 0).take(kept, 1)
                low = low[:n_keep, :n_keep]
        pk, pj, pd = near
        flat = ((d2 <= self.r_neigh ** 2) & low).ravel().nonzero()[0]
        if flat.size:
            kk, jj = np.divmod(flat, d2.shape[1])
            pk = np.concatenate([pk, kk])
            pj = np.concatenate([pj, n0 + jj])
            d_in = np.sqrt(np.maximum(d2.ravel().take(flat), 0.0)).astype(np.float32)
            pd = np.concatenate([pd, d_in])
            order = np.argsort(pk, kind="stable")
            pk, pj, pd = pk.take(order), pj.take(order), pd.take(order)
        return cand, (pk, pj, pd)

    def insert(self, n0: int, zk: np.ndarray, exp_parent: np.ndarray, actions: np.ndarray,
               pairs: tuple[np.ndarray, np.ndarray, np.ndarray],
               lengths: np.ndarray | None = None,
               via: list[np.ndarray | None] | None = None) -> None:
        """Step 4 (and 5): insert the kept nodes in order, each with choose-parent and
        rewiring; then record which of them connect to z_goal. Held expansions pass their
        costs (``lengths``: their steps' latent lengths plus the step cost) and intermediate
        latents ``via``."""
        tree, ck, eps = self.tree, self.checker, self.eps
        pk, pj, pd = pairs
        if self.step_pen:  # a policy edge is one step
            pd = pd + np.float32(self.step_pen)
        k_n = zk.shape[0]
        if n0 + k_n + 1 > tree.states.shape[0]:
            tree.reserve(n0 + k_n + 1)  # + 1: a scratch row for z_goal (see below)
        states = tree.states
        if lengths is None:  # one step each
            diff = zk - states.take(exp_parent, 0)
            d_exp = np.sqrt(c_einsum("ij,ij->i", diff, diff), dtype=np.float64)
            if self.step_pen:
                d_exp += self.step_pen
        else:
            d_exp = np.asarray(lengths, np.float64)
        diff = zk - self.z_goal
        d_goal = np.sqrt(c_einsum("ij,ij->i", diff, diff), dtype=np.float64)
        near_goal = (d_goal <= self.goal_radius).nonzero()[0]
        n_goal = near_goal.size
        cp = rw = _E
        if self.cfg.rewire and pk.size:
            init_cost = tree.cost.take(exp_parent) + d_exp
            cp, rw = screen_masks(tree.cost, n0, init_cost, exp_parent, pk, pj, pd, eps)
            cp, rw = cp.nonzero()[0], rw.nonzero()[0]
        n_cp = cp.size
        if n_goal or n_cp or rw.size:
            # rows n0.. of tree.states are free until the nodes are added: put the new
            # nodes (at their final rows) and z_goal there, so every edge end is a row
            states[n0:n0 + k_n] = zk
            g_row = n0 + k_n
            states[g_row] = self.z_goal
            if n_goal:
                src = np.concatenate((near_goal + n0, pj.take(cp), pk.take(rw) + n0))
                dst = np.concatenate((np.full(n_goal, g_row), pk.take(cp) + n0, pj.take(rw)))
            else:
                src = np.concatenate((pj.take(cp), pk.take(rw) + n0))
                dst = np.concatenate((pk.take(cp) + n0, pj.take(rw)))
            replay = np.ones(src.size, bool)
            replay[:n_goal] = False  # goal edges: the paper's tests only (see connect_goal)
            valid, edge_act = ck.check_edges(states.take(src, 0), states.take(dst, 0),
                                             replay=replay)
            self.n_edge_checks += int(valid.size)
        else:
            valid, edge_act = _NO_EDGES
        cp_ok = valid[n_goal: n_goal + n_cp]
        rw_ok = valid[n_goal + n_cp:]
        if np.count_nonzero(valid) > np.count_nonzero(valid[:n_goal]):
            self._insert_sequential(zk, exp_parent, actions, d_exp, pk, pj, pd, cp[cp_ok],
                                    edge_act[n_goal: n_goal + n_cp][cp_ok], rw[rw_ok],
                                    edge_act[n_goal + n_cp:][rw_ok], via)
        else:  # nothing to choose or rewire: every node keeps its propagated parent
            tree.add_many(zk, exp_parent, actions, EdgeKind.PROPAGATED, d_exp, via)
        self.selector.add_nodes(zk, n0 + pk, pj, d_goal)
        g_ok = valid[:n_goal]
        if n_goal and np.count_nonzero(g_ok):
            for k, a in zip(near_goal[g_ok].tolist(), edge_act[:n_goal][g_ok]):
                self.goal_nodes.append(n0 + k)
                self.goal_len.append(float(d_goal[k]) + self.step_pen)
                self.goal_action.append(a)

    def _insert_sequential(self, zk: np.ndarray, exp_parent: np.ndarray, actions: np.ndarray,
                           d_exp: np.ndarray, pk: np.ndarray, pj: np.ndarray, pd: np.ndarray,
                           cp_sel: np.ndarray, cp_act: np.ndarray,
                           rw_sel: np.ndarray, rw_act: np.ndarray,
                           via: list[np.ndarray | None] | None = None) -> None:
        """Add the K new nodes one at a time in insertion order, each with choose-parent
        over its valid parent candidates ``cp_sel`` and rewiring over its valid rewire
        candidates ``rw_sel`` (indices into the pairs, sorted by new node), with the
        current costs."""
        tree, eps = self.tree, self.eps
        k_n = zk.shape[0]
        rows = np.arange(k_n + 1)
        # Python lists from here on: scalar work (float32 -> Python float is exact); each
        # node's candidates are a slice [rows[k], rows[k + 1]) (the pairs are sorted by node)
        cp_rows = pk.take(cp_sel).searchsorted(rows).tolist()
        cp_j, cp_d = pj.take(cp_sel).tolist(), pd.take(cp_sel).tolist()
        rw_rows = pk.take(rw_sel).searchsorted(rows).tolist()
        rw_j, rw_d = pj.take(rw_sel).tolist(), pd.take(rw_sel).tolist()
        parents, lengths = exp_parent.tolist(), d_exp.tolist()
        for k in range(k_n):
            a0, a1 = cp_rows[k], cp_rows[k + 1]
            if a1 > a0:
                parent, elen, act, kind = choose_parent(
                    tree, parents[k], lengths[k], actions[k], cp_j[a0:a1], cp_d[a0:a1],
                    cp_act[a0:a1], eps)
            else:
                parent, elen, act, kind = parents[k], lengths[k], actions[k], EdgeKind.PROPAGATED
            held = via[k] if via is not None and kind == EdgeKind.PROPAGATED else None
            i = tree.add(zk[k], parent, act, kind, elen, held)
            b0, b1 = rw_rows[k], rw_rows[k + 1]
            if b1 > b0:
                self.n_rewired += rewire(tree, i, rw_j[b0:b1], rw_d[b0:b1], rw_act[b0:b1], eps)

    def connect_goal(self, nodes: np.ndarray) -> None:
        """Step 5 for given nodes (the root): record those within the goal radius whose edge
        to z_goal is valid. New nodes are checked inside ``insert``, in its edge call."""
        z = self.tree.states[nodes]
        d = np.linalg.norm(z - self.z_goal, axis=1)
        near = d <= self.goal_radius
        if not near.any():
            return
        zn = z[near]
        # the goal edge gets the paper's tests only: z_goal is an encoded image, not a tree
        # state, and MPC closes the last step in closed loop anyway
        valid, act = self.checker.check_edges(zn, np.broadcast_to(self.z_goal, zn.shape),
                                              replay=np.zeros(len(zn), bool))
        self.n_edge_checks += int(valid.size)
        for node, dist, a in zip(nodes[near][valid], d[near][valid], act[valid]):
            self.goal_nodes.append(int(node))
            self.goal_len.append(float(dist) + self.step_pen)
            self.goal_action.append(a)

    # --- solutions --------------------------------------------------------------------
    def best_goal(self) -> tuple[int, float]:
        """(index into goal_nodes, total cost) of the cheapest exact solution, or (-1, inf)."""
        if not self.goal_nodes:
            return -1, np.inf
        if self._goal_arr.size != len(self.goal_nodes):
            self._goal_arr = np.asarray(self.goal_nodes, np.int64)
            self._goal_len_arr = np.asarray(self.goal_len, np.float64)
        total = self.tree.cost.take(self._goal_arr) + self._goal_len_arr
        i = int(np.argmin(total))
        return i, float(total[i])

    def optimal(self) -> bool:
        """The best path already costs the straight-line lower bound: nothing to improve."""
        _, c = self.best_goal()
        # with a step cost every path pays at least one step (the goal edge)
        return c <= (self.lower_bound + self.step_pen) * (1 + 1e-9) + self.eps

    def result(self) -> PlanResult:
        tree = self.tree
        common = {
            "n_nodes": tree.n, "n_iter_done": self.n_iter_done,
            "n_rejected_density": self.n_rejected[REJECT_DENSITY],
            "n_rejected_variance": self.n_rejected[REJECT_VARIANCE],
            "n_rejected_bounds": self.n_rejected[REJECT_BOUNDS],
            "n_rejected_invalid": self.n_rejected[REJECT_INVALID],
            "n_discarded": self.n_discarded, "n_rewired": self.n_rewired,
            "n_edge_checks": self.n_edge_checks, "time_s": self.time_s, "planner": "elast",
            "tree": tree.snapshot(self.selector.count)}
        if self.trivial:
            return PlanResult.trivial_plan(self.z_start, self.action_dim,
                                           goal_distance=self.lower_bound, **common)
        gi, total = self.best_goal()
        if gi >= 0:
            node = self.goal_nodes[gi]
            lat, act, kind = tree.edge_steps(tree.path_to(node))
            latents = np.vstack([lat, self.z_goal[None]])
            actions = np.vstack([act, self.goal_action[gi][None]])
            kinds = np.append(kind, np.int8(EdgeKind.GOAL)).astype(np.int8)
            status, cost, gdist, msg = PlanStatus.EXACT, total, 0.0, ""
        else:
            node = self.selector.closest
            latents, actions, kinds = tree.edge_steps(tree.path_to(node))
            kinds = kinds.astype(np.int8)
            cost, gdist = float(tree.cost[node]), float(self.selector.closest_dist)
            if node == 0:
                status = PlanStatus.TIMEOUT
                msg = "no node got closer to the goal than the start"
            else:
                status = PlanStatus.APPROXIMATE
                msg = (f"goal not reached: the path ends {gdist:.4g} from z_goal "
                       f"(goal radius {self.goal_radius:.4g})")
                if gdist <= self.goal_radius:
                    msg += "; nodes lie within the radius but no valid edge reaches z_goal"
        latents = np.ascontiguousarray(latents, np.float32)
        actions = np.ascontiguousarray(actions, np.float32)
        res = PlanResult(status=status, latents=latents, actions=actions, edge_kinds=kinds,
                         cost=cost, goal_distance=gdist, message=msg,
                         replay_error=self.checker.replay_error(latents, actions), **common)
        log.debug("%s", res.summary())
        return res


def plan(model: LatentModel, z_start: np.ndarray, z_goal: np.ndarray,
         cfg: ElastCfg | None = None, ptc: Termination = None, *,
         goal_radius: float | None = None) -> PlanResult:
    """Plan one ELAST query in latent space, without OMPL.

    Args:
        model: a LatentModel (bound to its context).
        z_start, z_goal: (D,) float32 latents.
        cfg: ElastCfg (n_iter, probabilities, thresholds, ablations, seed...); None: defaults.
        ptc: when to stop early: a callable returning True (checked before every batch),
            a time limit in seconds, or None for all ``cfg.n_iter`` iterations.
        goal_radius: overrides ``cfg.goal_radius``.

    Returns:
        PlanResult. ``result.tree`` holds the final tree.
    """
    return ElastSearch(model, z_start, z_goal, cfg, goal_radius=goal_radius).run(ptc)
