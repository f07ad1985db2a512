"""PlanResult: what one planning query returns, for ELAST and the stock planners alike."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from elast_ompl.planner.tree import EdgeKind, TreeSnapshot

__all__ = ["REPLAY_ATOL", "TRIVIAL_MESSAGE", "PlanResult", "PlanStatus"]

#: a propagated edge replays to within this latent distance (``PlanResult.replay_error``):
#: the ensemble mean of a batched prediction and of a re-prediction differ by float32
#: round-off only (about 1e-7 measured, elast.py); what "replays exactly" means in the tests
REPLAY_ATOL = 1e-5
#: the message of the plan for a start that already is the goal (``PlanResult.trivial_plan``)
TRIVIAL_MESSAGE = "start equals goal: trivial plan with no actions"


class PlanStatus(str, Enum):
    """Outcome of a query, in OMPL's terms (``ob.PlannerStatus``)."""

    EXACT = "exact"  # the path ends at z_goal through a valid last edge
    APPROXIMATE = "approximate"  # the path ends at the node closest to z_goal
    TIMEOUT = "timeout"  # nothing useful: no node got closer to the goal than the start


@dataclass(frozen=True)
class PlanResult:
    """One planning query.

    Attributes:
        status: PlanStatus. ``exact`` is ``status is EXACT``.
        latents: (L, D) float32 path from z_start; an exact path ends at z_goal itself.
        actions: (L-1, A) float32; actions[i] leads from latents[i] to latents[i+1].
        edge_kinds: (L-1,) int8 EdgeKind per edge. PROPAGATED edges replay exactly under the
            ensemble mean; REWIRED (choose-parent/rewire) and GOAL edges carry the policy's
            proposal pi(a | z_i, z_j) and were never propagated: replaying them need not land
            on latents[i+1] (``replay_error`` says by how much). Stock planners' paths are
            all PROPAGATED.
        cost: path cost: the sum of the latent Euclidean lengths of its steps, plus
            ``step_cost * d_avg`` per step when the config sets a step cost (stock
            planners' paths are costed the same way).
        goal_distance: latent distance from the last path state to z_goal (0 when exact).
        n_nodes: tree size (for stock planners: OMPL's PlannerData vertex count).
        n_iter_done: candidate expansions made (stock planners: propagator calls).
        n_rejected_density, n_rejected_variance, n_rejected_bounds: rejected expansions;
            n_rejected_invalid: those the user's OMPL validity checks refused.
        n_discarded: valid expansions discarded within r_discard of a node.
        n_rewired: re-parentings by rewiring (choose-parent choices are counted in the
            REWIRED edge kinds of the tree, not here).
        n_edge_checks: edge-validity evaluations (choose-parent, rewire, goal edges).
        time_s: wall-clock planning time.
        planner: planner name ("elast", "rrt", "est", "kpiece1").
        trivial: the start already equals the goal; the path is the start alone.
        message: a human-readable summary of anything unusual (approximate, trivial...).
        replay_error: (L-1,) float32 distance between the ensemble-mean prediction of
            (latents[i], actions[i]) and latents[i+1].
        tree: the final search tree (ELAST only), excluded from repr.
    """

    status: PlanStatus
    latents: np.ndarray
    actions: np.ndarray
    edge_kinds: np.ndarray
    cost: float
    goal_distance: float
    n_nodes: int
    n_iter_done: int
    n_rejected_density: int = 0
    n_rejected_variance: int = 0
    n_rejected_bounds: int = 0
    n_rejected_invalid: int = 0
    n_discarded: int = 0
    n_rewired: int = 0
    n_edge_checks: int = 0
    time_s: float = 0.0
    planner: str = "elast"
    trivial: bool = False
    message: str = ""
    replay_error: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    tree: TreeSnapshot | None = field(default=None, repr=False, compare=False)
    exact: bool = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", PlanStatus(self.status))
        object.__setattr__(self, "exact", self.status is PlanStatus.EXACT)

    @classmethod
    def trivial_plan(cls, z_start: np.ndarray, action_dim: int, planner: str,
                     goal_distance: float = 0.0, **counts) -> PlanResult:
        """The answer to a query whose start already is the goal (within
        ``planner.search.SAME_STATE_ATOL``), for every planner alike: exact, the start
        alone, no actions; ``counts`` are further fields (``n_nodes`` defaults to 1,
        ``n_iter_done`` to 0)."""
        counts.setdefault("n_nodes", 1)
        counts.setdefault("n_iter_done", 0)
        return cls(status=PlanStatus.EXACT,
                   latents=np.asarray(z_start, np.float32).reshape(1, -1).copy(),
                   actions=np.zeros((0, int(action_dim)), np.float32),
                   edge_kinds=np.zeros(0, np.int8), cost=0.0, goal_distance=goal_distance,
                   planner=planner, trivial=True, message=TRIVIAL_MESSAGE, **counts)

    @property
    def solved(self) -> bool:
        """True for an exact or an approximate path (OMPL's ``bool(PlannerStatus)``)."""
        return self.status is not PlanStatus.TIMEOUT

    @property
    def n_policy_edges(self) -> int:
        """Path edges that were never propagated (REWIRED and GOAL)."""
        return int(np.count_nonzero(self.edge_kinds != EdgeKind.PROPAGATED))

    def summary(self) -> str:
        return (f"{self.planner}: {self.status.value}, {len(self.latents)} states, "
                f"cost {self.cost:.4g}, goal distance {self.goal_distance:.4g}, "
                f"{self.n_nodes} nodes, {self.n_iter_done} iterations, {self.time_s * 1e3:.1f} ms"
                + (f" ({self.message})" if self.message else ""))
