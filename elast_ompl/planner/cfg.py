"""ElastCfg: every knob of one ELAST query, and the per-environment defaults (appendix Table 3).

The defaults are the paper's (appendix A.1.2 and Table 3) where it gives them; the rest are
design decisions written down in the field docs. ``PLANNER_DEFAULTS`` is the one place the
per-environment numbers live; ``ElastCfg.for_env`` and ``MPCCfg.for_env`` read it.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass

from elast_ompl.protocols import R_DISCARD_SCALE, R_NEIGH_SCALE

__all__ = ["ACTION_SAMPLERS", "PLANNER_DEFAULTS", "ElastCfg", "EnvDefaults", "env_defaults",
           "resolve_goal_radius"]

TAU_T_CHOICES = (1, 2, 3, 5)
TAU_E_CHOICES = (95, 98, 99)
ACTION_SAMPLERS = ("uniform", "learned", "learned_goal")


@dataclass(frozen=True)
class ElastCfg:
    """Configuration of one ELAST query (docs/METHOD.md section 4, appendix Table 3).

    Attributes:
        n_iter: candidate expansions per query; rejected and discarded candidates count
            (Table 3: "sampled states, including rejections"). Too small: the tree never
            reaches the goal and the plan is approximate. Too large: planning time grows
            linearly, with diminishing returns once the path cost stops dropping.
        p_uniform: probability that an expansion starts from a node drawn uniformly.
            Too large: the tree thickens where it already is (uniform over nodes means
            dense regions are picked most) and explores slowly.
        p_sparse: probability that it starts from a node drawn with weight
            1 / (number of tree nodes within r_neigh). This drives exploration (D.5);
            p_sparse = 0 is the "no sparse sampling" ablation. Too large (with p_uniform
            near 0): interior regions are refined less, so paths stay longer.
        p_goal: probability that it starts from the node closest to z_goal. Too large: the
            search hammers a dead end (for example the near side of a wall) instead of
            exploring around it. p_uniform + p_sparse + p_goal must be 1.
        tau_t: density percentile (one of 1, 2, 3, 5): a transition scoring below the
            tau_t-th percentile of the data's transition scores is rejected. Too large:
            valid transitions are rejected and narrow passages close. Too small: implausible
            shortcuts (through walls) survive.
        tau_e: variance percentile (one of 95, 98, 99): a transition whose ensemble variance
            is above the tau_e-th percentile of the data's is rejected. Too small: the tree
            cannot leave the densest part of the data. Too large: the tree wanders where the
            dynamics model is guessing.
        goal_radius: a node this close (latent Euclidean) to z_goal may connect to it.
            None means r_neigh (docs/METHOD.md section 3; ``resolve_goal_radius``). Under
            OMPL the goal's threshold (set from this value by ``build_problem``) is the
            radius used. Too large: the last edge is a long jump that the policy cannot
            execute (it is still density- and variance-checked). Too small: exact solutions
            become rare.
        r_neigh_scale: r_neigh = r_neigh_scale * d_avg (Table 3: 1.5). The radius for
            choose-parent, rewiring and the sparse-selection neighbour count. Too large:
            long edges the policy executes poorly, and more edge checks per node. Too small:
            rewiring finds no neighbours and paths stay as random as they were grown.
        r_discard_scale: r_discard = r_discard_scale * d_avg (Table 3: 0.5). A new state this
            close to a tree node is discarded. Too large: the tree is too coarse to pass
            narrow gaps. Too small: many near-duplicate nodes, slower queries, and the sparse
            weights lose meaning.
        edge_replay_tol: an edge between two tree nodes (choose-parent, rewiring; not the
            goal edge, whose end is the encoded goal image) must also be executable:
            propagating the policy's action propose_action(z_i, z_j) with the ensemble mean
            must land within
            edge_replay_tol * d_avg of z_j. Our addition to the paper's density and
            variance tests (docs/PLANNER.md): without it, rewired edges that clip a wall
            corner pass the density test and the executed block pushes into the wall.
            None switches it off. Too large: unexecutable shortcuts survive. Too small:
            few rewired edges survive and paths stay as jagged as they were grown.
        batch_size: candidate expansions evaluated per model call. Batching changes the
            order of events against a one-at-a-time ELAST: the B nodes of a batch are
            selected from the tree as it was before the batch, and the edge candidates of
            choose-parent/rewire are screened with the costs from before the batch (an
            improvement that becomes possible only through another change in the same batch
            is left for a later batch). Insertion, the r_discard test (also against nodes
            inserted earlier in the same batch), choose-parent and rewiring themselves are
            sequential and exact. batch_size=1 is the unbatched algorithm. Too large: the
            tree grows in coarser steps and a time limit is checked less often. Too small:
            per-call overhead dominates (docs/SPEED.md, "Prototype measurements").
        use_rejection: False is the "no rejection" ablation (D.2): no density or variance
            test on expansions or edges. States outside the latent bounds are still
            rejected (they are not in the OMPL state space).
        single_model: True is the "single dynamics model" ablation (D.3): propagate with
            ensemble member 0 only. A single model has no predictive variance, so the
            variance test is off; the density test stays.
        rewire: False is the "no rewiring" ablation (D.4): every node keeps the parent it
            was propagated from (no choose-parent, no rewiring).
        index_dims: at most this many dimensions for the projection behind the neighbour
            grid (0: brute-force distances to every node). The projection is refitted to
            the tree's principal axes as it grows, keeping the axes along which the tree
            spans at least 3 grid cells (at least 2). Too large: up to 3**(index_dims-1)
            cell ranges per query. Too small: many false candidates per cell when the
            latent manifold has more dimensions than the grid.
        action_sampler: where an expansion's action comes from. "uniform": uniformly from
            the action box (the paper's). "learned": the model's action proposal, a
            mixture density over the data's actions given the latent state (issue-tracked
            future work of appendix D.10; docs/PLANNER.md "Learned action proposals");
            "learned_goal": the same given the state and the latent goal. A model without
            a proposal refuses the learned ones. Uniform wastes expansions where the useful
            actions are a thin set (closing a gripper on a handle); learned ones can stop
            exploring where the data never went, hence ``proposal_uniform_fraction``.
        proposal_uniform_fraction: with a learned sampler, each expansion still draws its
            action uniformly with this probability, so the tree keeps exploring. 1.0 is
            uniform; 0.0 learned only.
        min_duration, max_duration: how many model steps one expansion holds its sampled
            action, drawn uniformly in [min_duration, max_duration] per expansion (OMPL's
            min/max control duration; the stock planners in a LatentProblem get the same
            range). 1, 1 is the paper's one-step expansion. A held expansion is tested step
            by step (bounds, variance and density on every step: a held action is only as
            valid as its worst step) and becomes one tree node; the path it returns lists
            every step, so the MPC loop executes it unchanged. Edges made by choose-parent,
            rewiring and the goal connection stay one policy step. Longer holds help where
            one step moves the latent far less than r_discard (docs/PLANNER.md, "Held
            expansions, step cost, and executing the plan's actions"): otherwise every
            expansion lands within r_discard of its parent and the tree cannot leave its
            start. Too long: the tree cannot turn in narrow
            places and compounding model error grows with every step of a hold.
        step_cost: what each model step of an edge adds to its cost, in d_avg, on top of
            its latent length (0: the paper's cost, latent length alone). Where the
            latent is uneven (a step near the start moves it a fraction of what a step
            elsewhere does) the shortest latent path can take many more steps than the
            task allows; a step cost trades latent length for fewer steps. Too large:
            paths take long latent detours that save a step.
        seed: seed of the planner's own random generator. Same seed, same model and same
            number of completed iterations: the same plan. The stock planners built by
            name in a LatentProblem are seeded from it on request (``reseed_ompl`` of
            ``plan_with``/``build_problem``/``LatentProblem.set_planner``; the MPC loop's
            ``MPCCfg.reseed_ompl``, on by default).
    """

    n_iter: int = 5000
    p_uniform: float = 0.2
    p_sparse: float = 0.78
    p_goal: float = 0.02
    tau_t: int = 2
    tau_e: int = 99
    goal_radius: float | None = None
    r_neigh_scale: float = R_NEIGH_SCALE
    r_discard_scale: float = R_DISCARD_SCALE
    edge_replay_tol: float | None = 0.3
    batch_size: int = 64
    use_rejection: bool = True
    single_model: bool = False
    rewire: bool = True
    index_dims: int = 4
    action_sampler: str = "uniform"
    proposal_uniform_fraction: float = 0.2
    min_duration: int = 1
    max_duration: int = 1
    step_cost: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        problems = []
        if int(self.n_iter) != self.n_iter or self.n_iter < 0:
            problems.append(f"n_iter must be a non-negative integer, got {self.n_iter!r}")
        for name in ("p_uniform", "p_sparse", "p_goal"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                problems.append(f"{name} must lie in [0, 1], got {v!r}")
        total = self.p_uniform + self.p_sparse + self.p_goal
        if abs(total - 1.0) > 1e-6:
            problems.append(
                f"p_uniform + p_sparse + p_goal must be 1, got {total:.6g} "
                f"({self.p_uniform} + {self.p_sparse} + {self.p_goal})")
        if self.tau_t not in TAU_T_CHOICES:
            problems.append(f"tau_t must be one of {TAU_T_CHOICES}, got {self.tau_t!r}")
        if self.tau_e not in TAU_E_CHOICES:
            problems.append(f"tau_e must be one of {TAU_E_CHOICES}, got {self.tau_e!r}")
        if self.goal_radius is not None and not 0 < self.goal_radius < math.inf:
            problems.append(f"goal_radius must be positive and finite, or None (r_neigh), "
                            f"got {self.goal_radius!r}")
        if not self.r_neigh_scale > 0 or not self.r_discard_scale > 0:
            problems.append("r_neigh_scale and r_discard_scale must be positive")
        if self.r_discard_scale >= self.r_neigh_scale:
            problems.append("r_discard_scale must be smaller than r_neigh_scale")
        if self.edge_replay_tol is not None and not 0 < self.edge_replay_tol < math.inf:
            problems.append(f"edge_replay_tol must be positive and finite, or None, got "
                            f"{self.edge_replay_tol!r}")
        if int(self.batch_size) != self.batch_size or self.batch_size < 1:
            problems.append(f"batch_size must be a positive integer, got {self.batch_size!r}")
        if self.action_sampler not in ACTION_SAMPLERS:
            problems.append(f"action_sampler must be one of {ACTION_SAMPLERS}, got "
                            f"{self.action_sampler!r}")
        if not 0.0 <= self.proposal_uniform_fraction <= 1.0:
            problems.append(f"proposal_uniform_fraction must lie in [0, 1], got "
                            f"{self.proposal_uniform_fraction!r}")
        if not 0.0 <= self.step_cost < math.inf:
            problems.append(f"step_cost must be non-negative and finite, got {self.step_cost!r}")
        durations_ok = True
        for name in ("min_duration", "max_duration"):
            v = getattr(self, name)
            try:
                ok = not isinstance(v, bool) and operator.index(v) >= 1
            except TypeError:
                ok = False
            if not ok:
                durations_ok = False
                problems.append(f"{name} must be a positive integer (model steps), got {v!r}")
        if durations_ok and self.min_duration > self.max_duration:
            problems.append(f"min_duration ({self.min_duration}) must not exceed max_duration "
                            f"({self.max_duration})")
        if self.index_dims not in range(7):
            problems.append(f"index_dims must be 0..6, got {self.index_dims!r}")
        if problems:
            raise ValueError("invalid ElastCfg: " + "; ".join(problems))

    def replace(self, **changes) -> ElastCfg:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def mean_duration(self) -> float:
        """Expected model steps per expansion: what an expansion costs in propagations."""
        return 0.5 * (self.min_duration + self.max_duration)

    @classmethod
    def for_env(cls, env: str, **overrides) -> ElastCfg:
        """The planner defaults of ``env`` (a short name such as "BlockS": Table 3's n_iter,
        and its control durations, step cost and action sampler, ``PLANNER_DEFAULTS``), plus
        overrides."""
        d = env_defaults(env)
        return cls(**{"n_iter": d.n_iter, "min_duration": d.duration[0],
                      "max_duration": d.duration[1], "step_cost": d.step_cost,
                      "action_sampler": d.action_sampler, **overrides})


def resolve_goal_radius(goal_radius: float | None, d_avg: float,
                        r_neigh_scale: float = R_NEIGH_SCALE) -> float:
    """A planner's goal radius: ``goal_radius`` where one is set, else r_neigh
    (``r_neigh_scale`` d_avg, Table 3's 1.5 by default): the latent distance within which a
    path counts as reaching z_goal. ELAST's search, the OMPL problem's goal threshold (the
    stock planners'), CEM and collocation all take it from here."""
    return float(goal_radius) if goal_radius is not None else r_neigh_scale * float(d_avg)


@dataclass(frozen=True)
class EnvDefaults:
    """Per-environment planning numbers from the appendix.

    Attributes:
        n_iter: planner iterations per query (A.1.2, Table 3).
        n_replan: MPC steps between replans (A.1.2).
        feedback: the MPC loop's execution feedback is on by default (``MPCCfg.feedback``;
            ours, not the appendix's: where the model cannot know the whole scene).
        duration: (min, max) model steps an expansion holds its action
            (``ElastCfg.min_duration``, ``max_duration``; ours, the paper's is (1, 1)).
        step_cost: ``ElastCfg.step_cost`` (ours; the paper's is 0).
        executor: ``MPCCfg.executor``, "policy" (the paper's), "plan" or "progress" (ours).
        action_sampler: ``ElastCfg.action_sampler`` ("uniform", the paper's, or a learned
            proposal: the task's model must then carry one).
    """

    n_iter: int
    n_replan: int
    feedback: bool = False
    duration: tuple[int, int] = (1, 1)
    step_cost: float = 0.0
    executor: str = "policy"
    action_sampler: str = "uniform"


# Appendix A.1.2 (n_iter, n_replan). Table 6's step limits belong to the environments
# (``envs.STEP_LIMITS``); an episode takes its environment's (``MPCCfg.step_limit``).
# BlockParam8 is the D.7 variant of BlockParam; the appendix gives it no numbers of its own,
# so it takes BlockParam's n_iter and n_replan.
PLANNER_DEFAULTS: dict[str, EnvDefaults] = {
    "BlockS": EnvDefaults(n_iter=10000, n_replan=50),
    # BlockAsym: 10000, not the appendix's 5000 (docs/PLANNER.md): the route around the
    # central block is as long as BlockS-hard's, and at 5000 no plan of 50 hard cases
    # reached the goal (case 0: approximate, 5 latent units short; exact at 10000)
    "BlockAsym": EnvDefaults(n_iter=10000, n_replan=25),
    # BlockParam and BlockParam8: execution feedback on (docs/PLANNER.md, "Execution
    # feedback"): their obstacles change every episode and the model reads them only through
    # the context, so where it gets one wrong (BlockParam8: an obstacle the 16-d context
    # vector does not show; BlockParam seed 2: the wall's end taken as passable) every replan
    # repeats the push into it. The fixed-scene tasks keep the paper's loop.
    "BlockParam": EnvDefaults(n_iter=5000, n_replan=25, feedback=True),
    "BlockParam8": EnvDefaults(n_iter=5000, n_replan=25, feedback=True),
    # PlanarArm: execution feedback on, like the other tasks whose obstacles change every
    # episode, and n_iter 10000 (Table 3: 5000), both chosen on validation cases: at 5000 a
    # first query's tree ends 13-16 d_avg short of a goal 40 d_avg away, 4 of 5 expansions
    # discarded (docs/PLANNER.md, "Defaults checked on validation cases"); the progress
    # executor, chosen on validation cases too: 65 of 80 against 55 of 80 with the policy's,
    # in a fifth fewer steps (docs/PLANNER.md, "The progress executor")
    "PlanarArm": EnvDefaults(n_iter=10000, n_replan=25, feedback=True, executor="progress"),
    "Reach": EnvDefaults(n_iter=7500, n_replan=25),
    # Button and Drawer: held expansions of 3 steps, a step cost of 1 d_avg, the
    # goal-conditioned action proposal, the plan's own actions executed, n_iter 10000
    # (Button's appendix value: 7500) and a replan every 25 steps (appendix: 50), chosen on
    # validation cases (docs/PLANNER.md, "Held expansions, step cost, and
    # executing the plan's actions")
    "Button": EnvDefaults(n_iter=10000, n_replan=25, duration=(3, 3), step_cost=1.0,
                          executor="plan", action_sampler="learned_goal"),
    "Drawer": EnvDefaults(n_iter=10000, n_replan=25, duration=(3, 3), step_cost=1.0,
                          executor="plan", action_sampler="learned_goal"),
    # Hammer (tracking hand, own scripted grasp): Drawer's settings at three times the
    # budget, chosen on validation cases 1000-1039: n_iter 30000 solved 9 of 40 with the goal
    # proposal against 3 of 40 at 10000, and 0 of 40 with uniform actions; the appendix's
    # n_iter 500 with replanning every 3 steps 0 of 20 (docs/MODELS.md, "Hammer")
    "Hammer": EnvDefaults(n_iter=30000, n_replan=25, duration=(3, 3), step_cost=1.0,
                          executor="plan", action_sampler="learned_goal"),
    "Cable": EnvDefaults(n_iter=5000, n_replan=25),
    "CableParam": EnvDefaults(n_iter=5000, n_replan=25),
}


def env_defaults(env: str) -> EnvDefaults:
    """The appendix numbers for a short environment name; KeyError lists the known names."""
    try:
        return PLANNER_DEFAULTS[env]
    except KeyError:
        raise KeyError(f"no planner defaults for environment {env!r}; known: "
                       f"{sorted(PLANNER_DEFAULTS)}") from None
