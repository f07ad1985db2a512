"""CPC-CEM (appendix C.1): the cross-entropy method on the ELAST latent space and ensemble.

Candidates are action sequences (H, A); each is rolled out with the ensemble mean from the
current latent and scored by the sum over the rollout of the latent Euclidean distance to
z_goal. The sampling distribution is an independent Gaussian per step and action dimension,
refitted to the elites each iteration. No density or variance rejection: the baseline is
the paper's. One batched rollout (K candidates) per CEM iteration.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from elast_ompl.baselines.rollout import predict_mean, rollout_mean
from elast_ompl.planner.actions import noise_dim, proposal_of
from elast_ompl.planner.cfg import ACTION_SAMPLERS, resolve_goal_radius
from elast_ompl.planner.result import PlanResult, PlanStatus
from elast_ompl.planner.tree import EdgeKind
from elast_ompl.protocols import Calibration, LatentModel

__all__ = ["CEMCfg", "cem_plan", "shifted_plan"]


def shifted_plan(prev: np.ndarray | None, executed: int, horizon: int, low: np.ndarray,
                 high: np.ndarray) -> np.ndarray | None:
    """A warm start for the next CEM query: the previous plan's actions after the
    ``executed`` ones, padded to ``horizon`` with the bounds' centre (None without a
    previous plan)."""
    if prev is None:
        return None
    rest = prev[executed:]
    pad = np.repeat(((np.asarray(low) + np.asarray(high)) / 2)[None], horizon - len(rest), 0)
    return np.vstack([rest, pad]) if len(rest) else pad


@dataclass(frozen=True)
class CEMCfg:
    """CEM parameters (appendix Table 7 defaults).

    Attributes:
        horizon: H, actions per candidate sequence. Too small: the cost cannot see past a
            wall and the plan pushes into it. Too large: model errors compound along the
            rollout and the cost is dominated by states far in the future.
        candidates: K, sequences sampled per iteration. Too few: the elites are noise.
            Too many: more chance to find a sequence that exploits a model error (D.6).
        iterations: I, refits of the sampling distribution. Too few: the distribution
            barely moves from its prior; too many: it collapses on one local optimum.
        elite: sequences the distribution is refitted to. Must be < candidates.
        init_std: initial standard deviation as a fraction of the half action range.
            Too small: no exploration; too large: most samples clip at the bounds.
        min_std: floor of the standard deviation (same units), against early collapse.
        warm_start: start each replan from the previous mean, shifted by the steps
            executed (standard for MPC with CEM).
        n_replan: environment steps executed from a plan before replanning (C.1: 25).
        goal_radius: a rollout state this close to z_goal counts as reaching it (None:
            r_neigh); it decides only whether the plan is reported exact.
        action_sampler: "uniform" (the paper's): the first population is the Gaussian
            above. "learned" / "learned_goal": the first population is rolled out with the
            model's action proposal (``ElastCfg.action_sampler``; each action drawn given the
            rollout's current latent, and the goal for learned_goal), so CEM starts from
            the data's actions; the later iterations refit a Gaussian to the elites as
            usual. The warm-start mean still competes.
        seed: seed of the sampler; replan k uses seed + k.
    """

    horizon: int = 50
    candidates: int = 1000
    iterations: int = 10
    elite: int = 100
    init_std: float = 1.0
    min_std: float = 0.05
    warm_start: bool = True
    n_replan: int = 25
    goal_radius: float | None = None
    action_sampler: str = "uniform"
    seed: int = 0

    def __post_init__(self) -> None:
        bad = [n for n in ("horizon", "candidates", "iterations", "elite", "n_replan")
               if int(getattr(self, n)) != getattr(self, n) or getattr(self, n) < 1]
        if bad:
            raise ValueError(f"invalid CEMCfg: {', '.join(bad)} must be positive integers")
        if self.elite >= self.candidates:
            raise ValueError(f"invalid CEMCfg: elite ({self.elite}) must be smaller than "
                             f"candidates ({self.candidates})")
        if not (self.init_std > 0 and self.min_std >= 0):
            raise ValueError("invalid CEMCfg: init_std must be > 0 and min_std >= 0")
        if self.action_sampler not in ACTION_SAMPLERS:
            raise ValueError(f"invalid CEMCfg: action_sampler must be one of "
                             f"{ACTION_SAMPLERS}, got {self.action_sampler!r}")

    def replace(self, **changes) -> CEMCfg:
        return dataclasses.replace(self, **changes)

    @property
    def label(self) -> str:
        return f"I={self.iterations},H={self.horizon},K={self.candidates}"


def cem_plan(model: LatentModel, z_start: np.ndarray, z_goal: np.ndarray,
             cfg: CEMCfg = CEMCfg(), init_mean: np.ndarray | None = None,
             seed: int | None = None) -> PlanResult:
    """One CEM query. Returns a PlanResult whose actions are the final mean sequence
    (clipped) and whose latents are its ensemble-mean rollout (all edges PROPAGATED).

    Args:
        init_mean: (H, A) warm start (e.g. the previous plan shifted); None: the bounds'
            centre.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed if seed is None else seed)
    low = np.asarray(model.action_low, np.float32)
    high = np.asarray(model.action_high, np.float32)
    z_start = np.asarray(z_start, np.float32).reshape(-1)
    z_goal = np.asarray(z_goal, np.float32).reshape(-1)
    h, k, a_dim = cfg.horizon, cfg.candidates, low.shape[0]
    half = (high - low) / 2
    mean = np.broadcast_to((high + low) / 2, (h, a_dim)).astype(np.float32)
    if init_mean is not None:
        mean = np.clip(np.asarray(init_mean, np.float32).reshape(h, a_dim), low, high)
    std = np.broadcast_to(cfg.init_std * half, (h, a_dim)).astype(np.float32)
    floor = (cfg.min_std * half).astype(np.float32)
    proposal = proposal_of(model, cfg.action_sampler)
    for it in range(cfg.iterations):
        if it == 0 and proposal is not None:
            acts, zs = _proposal_population(model, proposal, z_start, k, h, rng,
                                            z_goal if cfg.action_sampler == "learned_goal"
                                            else None)
            acts[0] = mean
            zs[0] = rollout_mean(model, z_start, mean[None])[0]
        else:
            acts = mean + std * rng.standard_normal((k, h, a_dim), dtype=np.float32)
            acts[0] = mean  # the current mean competes too
            np.clip(acts, low, high, out=acts)
            zs = rollout_mean(model, z_start, acts)
        cost = np.linalg.norm(zs[:, 1:] - z_goal, axis=-1).sum(1)
        elites = acts[np.argpartition(cost, cfg.elite)[:cfg.elite]]
        mean = elites.mean(0)
        std = np.maximum(elites.std(0), floor)
    actions = np.clip(mean, low, high).astype(np.float32)
    latents = rollout_mean(model, z_start, actions[None])[0]
    dist = np.linalg.norm(latents - z_goal, axis=1)
    cal = Calibration.from_any(model.calibration)
    radius = resolve_goal_radius(cfg.goal_radius, cal.d_avg)
    exact = bool(dist.min() <= radius)
    return PlanResult(
        status=PlanStatus.EXACT if exact else PlanStatus.APPROXIMATE, latents=latents,
        actions=actions, edge_kinds=np.full(h, EdgeKind.PROPAGATED, np.int8),
        cost=float(np.linalg.norm(np.diff(latents, axis=0), axis=1).sum()),
        goal_distance=float(dist.min()), n_nodes=h + 1,
        n_iter_done=cfg.iterations * k, time_s=time.perf_counter() - t0, planner="cem",
        message="" if exact else f"the best rollout ends {dist.min():.3g} from z_goal "
                                 f"(goal radius {radius:.3g})",
        replay_error=np.zeros(h, np.float32))


def _proposal_population(model: LatentModel, proposal, z_start: np.ndarray, k: int, h: int,
                         rng: np.random.Generator, z_goal: np.ndarray | None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """k closed-loop rollouts of the action proposal: actions (k, h, A), latents
    (k, h + 1, D); each action drawn given the rollout's current latent."""
    d, a_dim = int(model.latent_dim), int(model.action_dim)
    zs = np.empty((k, h + 1, d), np.float32)
    acts = np.empty((k, h, a_dim), np.float32)
    zs[:, 0] = z_start
    for t in range(h):
        acts[:, t] = proposal.transform(zs[:, t], rng.random((k, noise_dim(a_dim))), z_goal)
        zs[:, t + 1] = predict_mean(model, zs[:, t], acts[:, t])
    return acts, zs
