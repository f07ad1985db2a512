"""CPC-Collocation (appendix C.2): latent states and actions optimised together.

Decision variables: the latents z_1..z_H and the actions u_0..u_{H-1} (H = the trajectory
resolution); z_0 is the encoded current image and stays fixed. The objective, with every
latent distance measured in units of d_avg (so the weights are dimensionless and the same
for every model)::

    w_dyn(i)  * sum_t |z_{t+1} - f(z_t, u_t)|^2 / d_avg^2     dynamics (ensemble mean f)
  + w_action  * sum_t |max(u_t - high, 0)|^2 + |max(low - u_t, 0)|^2     action bounds
  + w_path    * sum_t |z_{t+1} - z_t|^2 / d_avg^2             path cost (short, even steps)
  + w_goal    * |z_H - z_goal|^2 / d_avg^2                    boundary value at the end

minimised with Adam, its step size decaying geometrically. The dynamics weight grows
geometrically from ``w_dyn_start`` to ``w_dyn_end`` over the iterations (a penalty
continuation, as LatCo [43] does with its multiplier): early on the latents may leave the
dynamics' reach and find a route, late the path must be feasible. Initialisation: the
straight latent line from z_0 to z_goal, and actions from the policy between consecutive
points of it. The executed actions are the optimised u (clipped); the returned latents are
their ensemble-mean rollout, so the plan says honestly where the model thinks those actions
lead.

The weights were set by reasoning about scales, not tuned on test cases: with distances in
d_avg units one dynamics violation of one d_avg costs as much as w_dyn, and a straight path
of n steps of one d_avg costs w_path * n, so w_path << w_dyn_end keeps the path short
without trading feasibility for length; w_goal = 10 makes missing the goal by one d_avg as
bad as ten unit violations of the dynamics at the start, and no worse than the dynamics at
the end (w_dyn_end = 100). w_action = 100 keeps actions inside the bounds within a few
percent. docs/RESULTS.md reports the baseline with these weights.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from elast_ompl.baselines.rollout import predict_mean, predict_mean_and_vjp, rollout_mean
from elast_ompl.planner.cfg import resolve_goal_radius
from elast_ompl.planner.result import PlanResult, PlanStatus
from elast_ompl.planner.tree import EdgeKind
from elast_ompl.protocols import Calibration, LatentModel

__all__ = ["CollocationCfg", "collocation_plan"]


@dataclass(frozen=True)
class CollocationCfg:
    """Collocation parameters (appendix C.2: Adam, 2000 iterations, resolution 50).

    Attributes:
        resolution: H, latent states (and actions) of the trajectory. Too small: the goal
            is out of reach in H steps. Too large: more variables, slower and noisier.
        iterations: Adam steps per query. Too few: the dynamics term never dominates.
        lr: Adam's initial step size, in d_avg units for latents (actions: the same number
            in action units). Too large: oscillation; too small: nothing moves in time.
        lr_end: the step size at the last iteration (geometric decay from ``lr``). Adam's
            steps stay about lr long, so without decay the latents jitter by about lr per
            step and the residual adds up along an open-loop execution.
        w_dyn_start, w_dyn_end: the dynamics weight's geometric schedule.
        w_action: weight of the action-bound violation.
        w_path: weight of the squared path length.
        w_goal: weight of the squared distance of z_H to z_goal.
        n_replan: environment steps executed from a plan before replanning (25, as C.1).
        goal_radius: a rollout state this close to z_goal makes the plan exact (None:
            r_neigh); it changes only the reported status.
    """

    resolution: int = 50
    iterations: int = 2000
    lr: float = 0.05
    lr_end: float = 0.0005
    w_dyn_start: float = 1.0
    w_dyn_end: float = 100.0
    w_action: float = 100.0
    w_path: float = 0.1
    w_goal: float = 10.0
    n_replan: int = 25
    goal_radius: float | None = None

    def __post_init__(self) -> None:
        if min(self.resolution, self.iterations, self.n_replan) < 1:
            raise ValueError("invalid CollocationCfg: resolution, iterations and n_replan "
                             "must be >= 1")
        if not (self.lr > 0 and self.lr_end > 0 and self.w_dyn_start > 0 and self.w_dyn_end > 0):
            raise ValueError("invalid CollocationCfg: lr and the dynamics weights must be > 0")
        if min(self.w_action, self.w_path, self.w_goal) < 0:
            raise ValueError("invalid CollocationCfg: weights must be >= 0")

    def replace(self, **changes) -> CollocationCfg:
        return dataclasses.replace(self, **changes)


class _Adam:
    def __init__(self, shape_list, lr: float, b1: float = 0.9, b2: float = 0.999):
        self.m = [np.zeros(s, np.float32) for s in shape_list]
        self.v = [np.zeros(s, np.float32) for s in shape_list]
        self.lr, self.b1, self.b2, self.t = lr, b1, b2, 0

    def step(self, params, grads, lr_scale) -> None:
        self.t += 1
        c1, c2 = 1 - self.b1 ** self.t, 1 - self.b2 ** self.t
        for p, g, m, v, s in zip(params, grads, self.m, self.v, lr_scale):
            m *= self.b1
            m += (1 - self.b1) * g
            v *= self.b2
            v += (1 - self.b2) * g * g
            p -= (self.lr * s) * (m / c1) / (np.sqrt(v / c2) + 1e-8)


def collocation_plan(model: LatentModel, z_start: np.ndarray, z_goal: np.ndarray,
                     cfg: CollocationCfg = CollocationCfg()) -> PlanResult:
    """One collocation query; see the module docstring for the objective."""
    t0 = time.perf_counter()
    cal = Calibration.from_any(model.calibration)
    d2 = float(cal.d_avg) ** 2
    low = np.asarray(model.action_low, np.float32)
    high = np.asarray(model.action_high, np.float32)
    z0 = np.asarray(z_start, np.float32).reshape(-1)
    zg = np.asarray(z_goal, np.float32).reshape(-1)
    h = cfg.resolution
    s = np.linspace(0.0, 1.0, h + 1, dtype=np.float32)[:, None]
    line = (1 - s) * z0 + s * zg  # (H+1, D)
    z = line[1:].copy()  # z_1..z_H
    u = np.asarray(model.propose_action(line[:-1], line[1:]), np.float32).copy()
    adam = _Adam([z.shape, u.shape], cfg.lr)
    scales = (float(cal.d_avg), 1.0)
    n = max(cfg.iterations - 1, 1)
    ratio = (cfg.w_dyn_end / cfg.w_dyn_start) ** (1.0 / n)
    lr_ratio = (cfg.lr_end / cfg.lr) ** (1.0 / n)
    w_dyn = cfg.w_dyn_start
    for _ in range(cfg.iterations):
        prev = np.vstack([z0[None], z[:-1]])  # z_0..z_{H-1}
        pred, vjp = predict_mean_and_vjp(model, prev, u)
        r = z - pred  # dynamics residual (H, D)
        gz = (2 * w_dyn / d2) * r
        gprev, gu = vjp(-gz)
        gz[:-1] += gprev[1:]
        full = np.vstack([z0[None], z])
        step = np.diff(full, axis=0)  # (H, D)
        gpath = (2 * cfg.w_path / d2) * step
        gz += gpath
        gz[:-1] -= gpath[1:]
        gz[-1] += (2 * cfg.w_goal / d2) * (z[-1] - zg)
        gu = gu + 2 * cfg.w_action * (np.maximum(u - high, 0) - np.maximum(low - u, 0))
        adam.step([z, u], [gz, gu], scales)
        w_dyn *= ratio
        adam.lr *= lr_ratio
    if not (np.isfinite(z).all() and np.isfinite(u).all()):
        raise FloatingPointError("collocation diverged (NaN/inf); lower CollocationCfg.lr")
    residual = np.linalg.norm(z - predict_mean(model, np.vstack([z0[None], z[:-1]]), u),
                              axis=1)
    actions = np.clip(u, low, high).astype(np.float32)
    latents = rollout_mean(model, z0, actions[None])[0]
    dist = np.linalg.norm(latents - zg, axis=1)
    radius = resolve_goal_radius(cfg.goal_radius, cal.d_avg)
    exact = bool(dist.min() <= radius)
    msg = (f"dynamics residual of the optimised latents: mean {residual.mean() / cal.d_avg:.2f}"
           f" d_avg, max {residual.max() / cal.d_avg:.2f} d_avg")
    if not exact:
        msg = f"the rollout of the optimised actions ends {dist.min():.3g} from z_goal; " + msg
    return PlanResult(
        status=PlanStatus.EXACT if exact else PlanStatus.APPROXIMATE, latents=latents,
        actions=actions, edge_kinds=np.full(h, EdgeKind.PROPAGATED, np.int8),
        cost=float(np.linalg.norm(np.diff(latents, axis=0), axis=1).sum()),
        goal_distance=float(dist.min()), n_nodes=h + 1, n_iter_done=cfg.iterations,
        time_s=time.perf_counter() - t0, planner="collocation", message=msg,
        replay_error=np.zeros(h, np.float32))
