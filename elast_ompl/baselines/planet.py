"""PlaNet (appendix C.4) and LatCo (C.5): planning on PlaNet's recurrent state-space model.

Both plan from the filtered RSSM state of the episode so far (the posterior mean after every
observation and action) towards the goal image's features, maximising the model's
goal-conditioned reward summed over the horizon (``training.planet``: the reward is the
negative state distance to the goal, in units of the data's median distance):

- ``PlaNetController``: CEM with appendix Table 7's parameters (H 50, K 1000, I 10, 100
  elites), candidates rolled out with the prior's mean, warm-started from the previous plan
  shifted by the steps executed; replans every 25 steps (3 in Hammer), as C.4 says.
- ``LatCoController``: collocation (C.5): the latent states of the horizon and the actions are
  optimised together with Adam, the reward of the states against a dynamics residual (the
  state against the prior's step from the state before) whose weight grows geometrically
  over the iterations (a penalty continuation, from ``dyn_weight`` to ``dyn_weight_final``),
  and a penalty on actions outside their bounds. The executed actions are the optimised
  ones; the plan's predicted states are their rollout through the model, so what a plan
  says is what the model predicts for the actions, not the optimiser's states.

Each plan is a PlanResult like ELAST's: its latents are the CPC latents of the images the
model's decoder predicts along the plan (the episode's LatentModel encodes them), so plans
of every method are drawn in the same space; ``exact`` when one of them comes within the
goal radius of the goal's latent, as for CPC-CEM. The decoded images of every plan of the
episode are kept (``plan_images``) for pictures of the open-loop predictions.

The model is duck-typed (``training.planet.PlaNetWorld``): ``net`` (the torch module with
``prior``, ``reward``), ``initial``, ``observe``, ``goal`` (the reward head's goal input),
``decode``, ``action_low``, ``action_high``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from elast_ompl.baselines.cem import CEMCfg, shifted_plan
from elast_ompl.mpc import Episode, EpisodeResult, SequenceController
from elast_ompl.planner.cfg import resolve_goal_radius
from elast_ompl.planner.result import PlanResult, PlanStatus
from elast_ompl.planner.tree import EdgeKind
from elast_ompl.protocols import Calibration

__all__ = ["PlaNetPlanCfg", "LatCoCfg", "PlaNetController", "LatCoController",
           "planet_cem", "latco_plan", "rollout"]


#: PlaNet's CEM (appendix Table 7: H 50, K 1000, I 10, 100 elites) has CPC-CEM's parameters,
#: warm start and replanning (``n_replan``: 25, 3 in Hammer; replan k uses ``seed + k``);
#: its ``action_sampler`` stays "uniform" (PlaNet has no action proposal).
PlaNetPlanCfg = CEMCfg


@dataclass(frozen=True)
class LatCoCfg:
    """Collocation on the RSSM (C.5), with Adam.

    Attributes:
        horizon: states and actions optimised (C.2's resolution: 50).
        iterations: Adam steps (C.2's collocation: 2000; here 500: one step on the RSSM
            costs about 9 ms on one CPU thread, so 2000 would be 17 s a plan).
        lr: Adam's rate on the states and actions.
        dyn_weight, dyn_weight_final: the dynamics residual's weight at the first and the
            last iteration, grown geometrically between. Too small at the end: the states
            leave what the actions can reach and the plan's rollout does not follow them;
            too large at the start: the states cannot move from their initial rollout.
            The final weight was compared on 10 BlockS easy validation cases: 100 solved 6,
            1000 3, 10000 2 (``results/validation/BlockS_easy_latco_dyn_weight.json``);
            100 is the default.
        action_weight: the penalty on actions outside their bounds (squared excess).
        n_replan: steps executed from a plan (25, 3 in Hammer).
        goal_radius: as for PlaNetPlanCfg.
        seed: the initial actions' noise; replan k uses seed + k.
    """

    horizon: int = 50
    iterations: int = 500
    lr: float = 0.05
    dyn_weight: float = 1.0
    dyn_weight_final: float = 100.0
    action_weight: float = 100.0
    n_replan: int = 25
    goal_radius: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.horizon, self.iterations, self.n_replan) < 1:
            raise ValueError("invalid LatCoCfg: horizon, iterations, n_replan must be >= 1")
        if not (self.lr > 0 and 0 < self.dyn_weight <= self.dyn_weight_final
                and self.action_weight >= 0):
            raise ValueError("invalid LatCoCfg: lr > 0, 0 < dyn_weight <= dyn_weight_final, "
                             "action_weight >= 0")

    def replace(self, **changes) -> LatCoCfg:
        return dataclasses.replace(self, **changes)


def rollout(net, state, actions: torch.Tensor, goal: torch.Tensor):
    """Prior-mean rollouts of (K, H, A) actions from one state: features (K, H + 1, F) and
    the summed reward (K,) of the H predicted states."""
    k, h = actions.shape[:2]
    st = tuple(x.expand(k, -1) for x in state)
    g = goal.expand(k, -1)
    feats, ret = [torch.cat(st, -1)], torch.zeros(k)
    for t in range(h):
        st, _, _ = net.prior(st, actions[:, t])
        f = torch.cat(st, -1)
        feats.append(f)
        ret = ret + net.reward(f, g)
    return torch.stack(feats, 1), ret


def planet_cem(world, state, goal: torch.Tensor, cfg: PlaNetPlanCfg,
               init_mean: np.ndarray | None = None, seed: int = 0
               ) -> tuple[np.ndarray, torch.Tensor, float]:
    """One CEM query on the RSSM: the final mean action sequence (H, A), its rollout's
    features (H + 1, F) and its predicted return."""
    low = torch.from_numpy(world.action_low)
    high = torch.from_numpy(world.action_high)
    gen = torch.Generator().manual_seed(int(seed))
    h, a_dim = cfg.horizon, world.action_dim
    half = (high - low) / 2
    mean = ((high + low) / 2).expand(h, a_dim).clone()
    if init_mean is not None:
        mean = torch.clamp(torch.from_numpy(np.asarray(init_mean, np.float32)), low, high)
    std = (cfg.init_std * half).expand(h, a_dim).clone()
    floor = cfg.min_std * half
    with torch.no_grad():
        for _ in range(cfg.iterations):
            acts = mean + std * torch.randn((cfg.candidates, h, a_dim), generator=gen)
            acts[0] = mean
            acts = torch.maximum(torch.minimum(acts, high), low)
            _, ret = rollout(world.net, state, acts, goal)
            elites = acts[torch.topk(ret, cfg.elite).indices]
            mean, std = elites.mean(0), torch.maximum(elites.std(0), floor)
        actions = torch.maximum(torch.minimum(mean, high), low)
        feats, ret = rollout(world.net, state, actions[None], goal)
    return actions.numpy().astype(np.float32), feats[0], float(ret[0])


def latco_plan(world, state, goal: torch.Tensor, cfg: LatCoCfg, seed: int = 0
               ) -> tuple[np.ndarray, torch.Tensor, float]:
    """One collocation query on the RSSM (module docstring): the optimised actions (H, A),
    their rollout's features (H + 1, F) and its predicted return."""
    net = world.net
    low = torch.from_numpy(world.action_low)
    high = torch.from_numpy(world.action_high)
    gen = torch.Generator().manual_seed(int(seed))
    h = cfg.horizon
    d = state[0].shape[-1]
    acts = ((high + low) / 2 + 0.1 * (high - low) / 2
            * torch.randn((h, world.action_dim), generator=gen))
    with torch.no_grad():
        feats0, _ = rollout(net, state, acts[None], goal)
    states = feats0[0, 1:].clone().requires_grad_(True)
    acts = acts.clone().requires_grad_(True)
    opt = torch.optim.Adam([states, acts], lr=cfg.lr)
    first = torch.cat(state, -1)
    g = goal.expand(h, -1)
    growth = (cfg.dyn_weight_final / cfg.dyn_weight) ** (1 / max(cfg.iterations - 1, 1))
    lam = cfg.dyn_weight
    with torch.enable_grad():
        for _ in range(cfg.iterations):
            prev = torch.cat([first, states[:-1]], 0)
            (nh, ns), _, _ = net.prior((prev[:, :d], prev[:, d:]), acts)
            residual = (states - torch.cat([nh, ns], -1)).pow(2).sum()
            excess = (torch.relu(acts - high) + torch.relu(low - acts)).pow(2).sum()
            loss = -net.reward(states, g).sum() + lam * residual + cfg.action_weight * excess
            opt.zero_grad()
            loss.backward()
            opt.step()
            lam *= growth
    actions = torch.maximum(torch.minimum(acts.detach(), high), low)
    with torch.no_grad():
        feats, ret = rollout(net, state, actions[None], goal)
    return actions.numpy().astype(np.float32), feats[0], float(ret[0])


@dataclass(eq=False)
class _RSSMController(SequenceController):
    """What PlaNet and LatCo share: the belief over the episode, the goal's features, the
    plans as PlanResults (module docstring). PlaNet's model is its own: execution feedback,
    which corrects the CPC model, does not apply."""

    world: object = None
    feedback_mode = None

    def start_episode(self, episode: Episode) -> None:
        self.state = self.world.initial()
        self.prev_action: np.ndarray | None = None
        self.goal = self.world.goal(episode.goal_image, episode.context_image)
        self.plan_images: list[np.ndarray] = []

    def act(self, obs: np.ndarray, z: np.ndarray, res: EpisodeResult) -> np.ndarray:
        self.state = self.world.observe(self.state, self.prev_action, obs,
                                        self.episode.context_image)
        a = super().act(obs, z, res)
        self.prev_action = np.clip(a, self.world.action_low, self.world.action_high)
        return a

    def _result(self, actions: np.ndarray, feats: torch.Tensor, ret: float, t0: float,
                n_iter: int) -> PlanResult:
        model = self.episode.model
        images = self.world.decode(feats)
        self.plan_images.append(images)
        latents = np.asarray(model.encode(images), np.float32)
        dist = np.linalg.norm(latents - self.episode.z_goal, axis=1)
        radius = resolve_goal_radius(self.cfg.goal_radius,
                                     Calibration.from_any(model.calibration).d_avg)
        exact = bool(dist.min() <= radius)
        h = len(actions)
        return PlanResult(
            status=PlanStatus.EXACT if exact else PlanStatus.APPROXIMATE, latents=latents,
            actions=actions, edge_kinds=np.full(h, EdgeKind.PROPAGATED, np.int8),
            cost=float(np.linalg.norm(np.diff(latents, axis=0), axis=1).sum()),
            goal_distance=float(dist.min()), n_nodes=h + 1, n_iter_done=n_iter,
            time_s=time.perf_counter() - t0, planner=self.name,
            message="" if exact else (f"the decoded rollout ends {dist.min():.3g} from z_goal "
                                      f"(goal radius {radius:.3g}); predicted return {ret:.3g}"),
            replay_error=np.zeros(h, np.float32))


@dataclass(eq=False)
class PlaNetController(_RSSMController):
    """PlaNet + CEM (C.4) under MPC."""

    cfg: PlaNetPlanCfg = field(default_factory=PlaNetPlanCfg)
    name: str = "planet"

    def start_episode(self, episode: Episode) -> None:
        super().start_episode(episode)
        self._prev: np.ndarray | None = None

    def plan_sequence(self, obs: np.ndarray, z: np.ndarray, k: int,
                      executed: int) -> PlanResult:
        t0, cfg = time.perf_counter(), self.cfg
        init = (shifted_plan(self._prev, executed, cfg.horizon, self.world.action_low,
                             self.world.action_high) if cfg.warm_start else None)
        actions, feats, ret = planet_cem(self.world, self.state, self.goal, cfg, init,
                                         seed=cfg.seed + k)
        self._prev = actions
        return self._result(actions, feats, ret, t0, cfg.iterations * cfg.candidates)


@dataclass(eq=False)
class LatCoController(_RSSMController):
    """LatCo (C.5) under MPC."""

    cfg: LatCoCfg = field(default_factory=LatCoCfg)
    name: str = "latco"

    def plan_sequence(self, obs: np.ndarray, z: np.ndarray, k: int,
                      executed: int) -> PlanResult:
        t0 = time.perf_counter()
        actions, feats, ret = latco_plan(self.world, self.state, self.goal, self.cfg,
                                         seed=self.cfg.seed + k)
        return self._result(actions, feats, ret, t0, self.cfg.iterations)
