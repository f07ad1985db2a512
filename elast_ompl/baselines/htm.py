"""Hallucinative Topological Memory (appendix C.6) under MPC.

At every plan the controller hallucinates ``n_samples`` observations of the task's scene
with the memory's conditional VAE (conditioned on the context image where there is one),
adds the current observation and the goal image, scores every ordered pair with the
connectivity model, and keeps as edges the pairs scoring above the memory's calibrated
``edge_logit`` (a step the data makes); an edge costs 1 plus how much weaker than a typical
one-step pair it scores (``1 + sigmoid(near_logit - score)``). Dijkstra's shortest path
from the observation to the goal gives the waypoint images. Between plans the inverse model
drives the system towards the waypoint it is aiming at: the furthest of the next
``lookahead`` waypoints the connectivity model scores as one step from the current
observation, else the next one; it replans every ``n_replan`` steps (C.6: 10) and when the
path is used up. Where the goal is not connected to the observation the plan is
approximate: the path to the node the goal is best connected to, then the goal.

The plan's latents are the CPC latents of the waypoint images (the episode's LatentModel
encodes them), so every method's plans are drawn in the same space; the waypoint images of
every plan of the episode are kept (``plan_images``) for pictures like the appendix's
Figure 10.

The memory is duck-typed (``training.htm.HTMMemory``): ``hallucinate``, ``embed``,
``logits``, ``act``, ``edge_logit``, ``near_logit``, ``action_low``, ``action_high``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from elast_ompl.mpc import Episode, EpisodeResult
from elast_ompl.planner.cfg import resolve_goal_radius
from elast_ompl.planner.result import PlanResult, PlanStatus
from elast_ompl.planner.tree import EdgeKind
from elast_ompl.protocols import Calibration

__all__ = ["HTMPlanCfg", "HTMController", "shortest_path"]


@dataclass(frozen=True)
class HTMPlanCfg:
    """HTM's planner.

    Attributes:
        n_samples: hallucinated observations per plan. Too few: the graph has gaps
            between start and goal; too many: more chances of a false shortcut.
        n_replan: steps between plans (C.6: 10).
        lookahead: waypoints ahead the executor may aim at when the connectivity model
            scores them one step away.
        goal_radius: how close (in the CPC latent; None: the planner's r_neigh) an
            approximate plan's last hallucinated waypoint came to the goal, for its message.
            A plan is exact when the goal is connected to the observation in the graph.
        seed: the hallucinations' seed; plan k uses seed + k.
    """

    n_samples: int = 300
    n_replan: int = 10
    lookahead: int = 3
    goal_radius: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.n_samples, self.n_replan, self.lookahead) < 1:
            raise ValueError("invalid HTMPlanCfg: n_samples, n_replan, lookahead must be >= 1")

    def replace(self, **changes) -> HTMPlanCfg:
        return dataclasses.replace(self, **changes)


def shortest_path(cost: np.ndarray, start: int, goal: int) -> tuple[list[int], np.ndarray]:
    """Dijkstra on a dense (N, N) cost matrix (inf: no edge): the node list from ``start``
    to ``goal`` (empty when unreachable) and the distance of every node from ``start``."""
    n = len(cost)
    dist = np.full(n, np.inf)
    prev = np.full(n, -1)
    done = np.zeros(n, bool)
    dist[start] = 0.0
    for _ in range(n):
        d = np.where(done, np.inf, dist)
        u = int(np.argmin(d))
        if not np.isfinite(d[u]):
            break
        done[u] = True
        if u == goal:
            break
        alt = dist[u] + cost[u]
        better = (alt < dist) & ~done
        dist[better], prev[better] = alt[better], u
    if not np.isfinite(dist[goal]):
        return [], dist
    path, u = [goal], goal
    while u != start:
        u = int(prev[u])
        path.append(u)
    return path[::-1], dist


@dataclass(eq=False)
class HTMController:
    """HTM (C.6) as an MPC ``Controller`` (module docstring). Its models are its own:
    execution feedback, which corrects the CPC model, does not apply."""

    memory: object
    cfg: HTMPlanCfg = field(default_factory=HTMPlanCfg)
    name: str = "htm"
    feedback_mode = None

    def reset(self, episode: Episode) -> None:
        self.episode = episode
        self.path: np.ndarray | None = None  # waypoint images, the observation first
        self.path_emb: np.ndarray | None = None
        self.idx, self.since_plan = 0, 0
        self.plan_images: list[np.ndarray] = []
        ctx = episode.context_image
        self.goal_emb = self.memory.embed(episode.goal_image[None], ctx)

    def replan(self) -> None:
        self.path = None

    def act(self, obs: np.ndarray, z: np.ndarray, res: EpisodeResult) -> np.ndarray:
        ctx = self.episode.context_image
        e_now = self.memory.embed(obs[None], ctx)
        if (self.path is None or self.since_plan >= self.cfg.n_replan
                or self.idx >= len(self.path) - 1):
            res.add_plan(self._plan(obs, e_now, len(res.plans)))
        # aim at the furthest of the next `lookahead` waypoints one step away, else the next
        last = len(self.path) - 1
        ahead = np.arange(self.idx + 1, min(self.idx + 1 + self.cfg.lookahead, last + 1))
        scores = self.memory.logits(e_now, self.path_emb[ahead])[0]
        ok = np.flatnonzero(scores >= self.memory.edge_logit)
        target = int(ahead[ok.max()]) if len(ok) else int(ahead[0])
        # the waypoints before the target count as passed
        self.idx = target - 1 if target - 1 > self.idx else self.idx
        if len(ok) and scores[ok.max()] >= self.memory.near_logit:
            self.idx = target  # as close as a typical step: the next act aims past it
        self.since_plan += 1
        return self.memory.act(obs, self.path[target], ctx)

    def _plan(self, obs: np.ndarray, e_now: np.ndarray, k: int) -> PlanResult:
        t0, mem, cfg, ep = time.perf_counter(), self.memory, self.cfg, self.episode
        imgs = mem.hallucinate(cfg.n_samples, ep.context_image, cfg.seed + k)
        nodes = np.concatenate([obs[None], imgs, ep.goal_image[None]])
        emb = np.concatenate([e_now, mem.embed(imgs, ep.context_image), self.goal_emb])
        lg = mem.logits(emb, emb)
        cost = np.where(lg >= mem.edge_logit, 1.0 + 1.0 / (1.0 + np.exp(lg - mem.near_logit)),
                        np.inf)
        np.fill_diagonal(cost, np.inf)
        goal = len(nodes) - 1
        path, dist = shortest_path(cost, 0, goal)
        exact_graph = bool(path)
        if not path:  # the node best connected to the goal among those reached, then the goal
            reached = np.flatnonzero(np.isfinite(dist))
            best = int(reached[np.argmax(lg[reached, goal])])
            path = (shortest_path(cost, 0, best)[0] if best != 0 else [0]) + [goal]
        waypoints, self.path_emb = nodes[path], emb[path]
        self.path, self.idx, self.since_plan = waypoints, 0, 0
        self.plan_images.append(waypoints)
        latents = np.asarray(ep.model.encode(waypoints), np.float32)
        radius = resolve_goal_radius(cfg.goal_radius,
                                     Calibration.from_any(ep.model.calibration).d_avg)
        gap = float(np.linalg.norm(latents[-2] - ep.z_goal)) if len(latents) > 1 else 0.0
        h = len(path) - 1
        actions = np.stack([mem.act(waypoints[i], waypoints[i + 1], ep.context_image)
                            for i in range(h)]) if h else np.zeros((0, len(mem.action_low)))
        return PlanResult(
            status=PlanStatus.EXACT if exact_graph else PlanStatus.APPROXIMATE,
            latents=latents, actions=actions.astype(np.float32),
            edge_kinds=np.full(h, EdgeKind.REWIRED, np.int8),
            cost=float(np.linalg.norm(np.diff(latents, axis=0), axis=1).sum()),
            goal_distance=0.0 if exact_graph else gap, n_nodes=len(nodes),
            n_iter_done=cfg.n_samples, time_s=time.perf_counter() - t0, planner=self.name,
            message="" if exact_graph else (
                f"the goal is not connected to the observation in the memory's graph; "
                f"heading for the node best connected to it ({gap:.3g} from z_goal, goal "
                f"radius {radius:.3g})"),
            replay_error=np.zeros(h, np.float32))
