"""The learned action proposal: where ELAST draws its expansion actions from
(``ElastCfg.action_sampler``, ``elast_ompl/planner/actions.py``).

Two mixture density networks over the data's actions, fitted by maximum likelihood on a
trained bundle's frozen latents of the same dataset:

* p(a | z[, c]): the data policy's actions in each latent state (``learned``);
* p(a | z, z_goal[, c]): the same given a goal z_goal = z_{t+k}, k ~ U{1..T-t} of the same
  trajectory (``learned_goal``), the goals of the GCBC baselines.

Each outputs K Gaussian components over the normalised action box [-1, 1]^A (weights,
means, log scales). They are stored beside the bundle and loaded with it::

    <bundle>/proposal/
        config.json     format, the ProposalCfg, seed, sha256 of weights.pt and the parent
                        bundle's weights_sha256 (a proposal of another encoder is refused)
        weights.pt      both nets' state dicts
        metrics/*.csv   per-step training metrics (negative log-likelihoods)

Training resumes from ``proposal/.work``; ``config.json`` is written last. A bundle
without a proposal loads and plans with uniform actions; ``load_bundle`` attaches one
where it exists (``model.action_proposal``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from training.bundle import BundleError, short_env
from training.companions import (
    CompanionResult,
    cfg_from_dict,
    dataset_latents,
    finish_companion,
    load_state,
    parent_bundle,
    read_companion,
    start_companion,
)
from training.config import ProposalCfg
from training.data import TrainingData
from training.fit import fit, torch_threads
from training.nets import MLP
from training.runtime import NumpyMLP

__all__ = ["PROPOSAL_FORMAT", "ActionMDN", "MixtureProposal", "ProposalNets", "proposal_dir",
           "train_proposal", "load_proposal"]

PROPOSAL_FORMAT = "elast-proposal/1"
KIND = "proposal"


class MixtureProposal:
    """A Gaussian mixture over actions, its parameters computed from the state.

    The mixture lives in the normalised box [-1, 1]^A (the action bounds mapped affinely);
    a sample is clipped to the box, so saturated data actions (exactly at a bound) keep
    their mass at the bound and every sample is a valid action.

    Args:
        state_net: x (B, D [+ C]) -> (B, K (1 + 2A)) raw outputs: K logits, K x A means,
            K x A log scales (clamped to [min_log_std, 2]).
        goal_net: the same for x = [z, z_goal (, c)], or None (no goal variant).
        components: K.
        action_low, action_high: (A,) bounds.
        min_log_std: the log scales' floor.
        context: (C,) context vector appended to every input (parameterised environments),
            or None.
    """

    def __init__(self, state_net: Callable[[np.ndarray], np.ndarray],
                 goal_net: Callable[[np.ndarray], np.ndarray] | None, components: int,
                 action_low: np.ndarray, action_high: np.ndarray, min_log_std: float = -5.0,
                 context: np.ndarray | None = None):
        self._state_net, self._goal_net = state_net, goal_net
        self.components = int(components)
        self.action_low = np.asarray(action_low, np.float32)
        self.action_high = np.asarray(action_high, np.float32)
        self.action_dim = int(self.action_low.shape[0])
        self.min_log_std = float(min_log_std)
        self._c = None if context is None else np.asarray(context, np.float32)
        self.goal_conditioned = goal_net is not None
        self._arange_a = np.arange(self.action_dim)
        self._half_span = 0.5 * (self.action_high - self.action_low)

    def with_context(self, context: np.ndarray | None) -> MixtureProposal:
        """The same proposal reading the context vector ``context``."""
        return MixtureProposal(self._state_net, self._goal_net, self.components,
                               self.action_low, self.action_high, self.min_log_std, context)

    def _raw(self, z: np.ndarray, z_goal: np.ndarray | None) -> np.ndarray:
        """The network's output (B, K (1 + 2A)) for the states z (and goal)."""
        z = np.asarray(z, np.float32)
        parts = [z]
        net = self._state_net
        if z_goal is not None:
            if self._goal_net is None:
                raise ValueError("this proposal is conditioned on the state only; pass no "
                                 "z_goal")
            parts.append(np.broadcast_to(np.asarray(z_goal, np.float32), z.shape))
            net = self._goal_net
        if self._c is not None:
            parts.append(np.broadcast_to(self._c, (z.shape[0], self._c.shape[0])))
        return net(np.concatenate(parts, axis=1) if len(parts) > 1 else z)

    def params(self, z: np.ndarray, z_goal: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(log weights (B, K), means (B, K, A), log scales (B, K, A)) in the normalised box."""
        out = self._raw(z, z_goal)
        k, a = self.components, self.action_dim
        logits = out[:, :k]
        log_w = logits - logits.max(axis=1, keepdims=True)
        log_w -= np.log(np.exp(log_w).sum(axis=1, keepdims=True))
        mu = out[:, k:k + k * a].reshape(-1, k, a)
        log_s = np.clip(out[:, k + k * a:].reshape(-1, k, a), self.min_log_std, 2.0)
        return log_w, mu, log_s

    def transform(self, z: np.ndarray, noise: np.ndarray,
                  z_goal: np.ndarray | None = None) -> np.ndarray:
        """(B, A) float32 actions from uniform noise (B, 1 + 2A): column 0 picks a component
        by the cumulative weights, the others are Box-Muller pairs for the Gaussian draw;
        the draw is clipped to the box. Only the picked component's parameters are read."""
        out = self._raw(z, z_goal)
        noise = np.asarray(noise, np.float32)
        k, a = self.components, self.action_dim
        logits = out[:, :k]
        w = np.exp(logits - logits.max(axis=1, keepdims=True))
        cum = np.cumsum(w, axis=1)
        pick = (cum < noise[:, :1] * cum[:, -1:]).sum(axis=1)
        np.minimum(pick, k - 1, out=pick)
        rows = np.arange(out.shape[0])[:, None]
        cols = k + pick[:, None] * a + self._arange_a
        mu, log_s = out[rows, cols], out[rows, cols + k * a]
        np.clip(log_s, self.min_log_std, 2.0, out=log_s)
        u1 = np.maximum(1.0 - noise[:, 1:1 + a], np.float32(1e-30))  # (0, 1]: finite log
        normal = np.sqrt(-2.0 * np.log(u1)) * np.cos(np.float32(2 * np.pi) * noise[:, 1 + a:])
        u = mu + np.exp(log_s) * normal
        np.clip(u, -1.0, 1.0, out=u)
        return (self.action_low + (u + 1.0) * self._half_span).astype(np.float32)

    def inverse(self, z: np.ndarray, actions: np.ndarray,
                z_goal: np.ndarray | None = None) -> np.ndarray:
        """Noise (B, 1 + 2A) that ``transform`` maps to ``actions``: through the most
        likely component, a Box-Muller pair with the angle 0 or pi."""
        log_w, mu, log_s = self.params(z, z_goal)
        b, a = log_w.shape[0], self.action_dim
        pick = np.argmax(log_w, axis=1)
        rows = np.arange(b)
        cum = np.cumsum(np.exp(log_w), axis=1)
        lo = np.where(pick > 0, cum[rows, np.maximum(pick - 1, 0)], 0.0)
        u = np.empty((b, 1 + 2 * a))
        u[:, 0] = (lo + cum[rows, pick]) / 2 / cum[:, -1]
        un = 2.0 * (np.asarray(actions, np.float64) - self.action_low) / (
            self.action_high - self.action_low) - 1.0
        n = (un - mu[rows, pick]) / np.exp(log_s[rows, pick])
        u[:, 1:1 + a] = 1.0 - np.exp(-0.5 * n * n)
        u[:, 1 + a:] = np.where(n >= 0, 0.0, 0.5)
        return u

    def sample(self, z: np.ndarray, rng: np.random.Generator,
               z_goal: np.ndarray | None = None) -> np.ndarray:
        """(B, A) float32 actions drawn given z (``transform`` of fresh uniform noise)."""
        z = np.asarray(z, np.float32)
        return self.transform(z, rng.random((z.shape[0], 1 + 2 * self.action_dim)), z_goal)

    def log_prob(self, z: np.ndarray, a: np.ndarray, z_goal: np.ndarray | None = None
                 ) -> np.ndarray:
        """(B,) log density of the actions a (B, A) in the normalised box (before clipping)."""
        log_w, mu, log_s = self.params(z, z_goal)
        u = 2.0 * (np.asarray(a, np.float64) - self.action_low) / (
            self.action_high - self.action_low) - 1.0
        d = (u[:, None, :] - mu) / np.exp(log_s)
        comp = (-0.5 * d * d - log_s - 0.5 * np.log(2 * np.pi)).sum(-1)
        m = (log_w + comp).max(axis=1, keepdims=True)
        return (m[:, 0] + np.log(np.exp(log_w + comp - m).sum(axis=1))).astype(np.float32)


def proposal_dir(bundle_dir: str | Path) -> Path:
    """``<bundle>/proposal``."""
    return Path(bundle_dir) / "proposal"


class ActionMDN(nn.Module):
    """x -> a Gaussian mixture over the normalised action box (``MixtureProposal``'s
    output layout: K logits, K x A means, K x A log scales)."""

    def __init__(self, in_dim: int, action_dim: int, cfg: ProposalCfg):
        super().__init__()
        self.k, self.a, self.min_log_std = cfg.components, action_dim, cfg.min_log_std
        self.net = MLP(in_dim, cfg.components * (1 + 2 * action_dim), cfg.hidden)

    def nll(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Mean negative log-likelihood of the normalised actions u (B, A) given x."""
        out = self.net(x)
        k, a = self.k, self.a
        log_w = torch.log_softmax(out[:, :k], dim=1)
        mu = out[:, k:k + k * a].reshape(-1, k, a)
        log_s = out[:, k + k * a:].reshape(-1, k, a).clamp(self.min_log_std, 2.0)
        d = (u[:, None, :] - mu) * torch.exp(-log_s)
        comp = (-0.5 * d * d - log_s).sum(-1) - 0.5 * a * math.log(2 * math.pi)
        return -torch.logsumexp(log_w + comp, dim=1).mean()


class ProposalNets(nn.Module):
    """The state-conditioned and the goal-conditioned MDN, trained together."""

    def __init__(self, latent_dim: int, action_dim: int, ctx_dim: int, cfg: ProposalCfg):
        super().__init__()
        self.state = ActionMDN(latent_dim + ctx_dim, action_dim, cfg)
        self.goal = ActionMDN(2 * latent_dim + ctx_dim, action_dim, cfg)

    def loss(self, z, z_goal, u, c=None):
        xs = z if c is None else torch.cat([z, c], 1)
        xg = torch.cat([z, z_goal], 1) if c is None else torch.cat([z, z_goal, c], 1)
        nll_s, nll_g = self.state.nll(xs, u), self.goal.nll(xg, u)
        return nll_s + nll_g, {"nll_state": nll_s.item(), "nll_goal": nll_g.item()}


def train_proposal(data: TrainingData, bundle_dir: str | Path, cfg: ProposalCfg, *,
                   seed: int = 0, progress: bool = True, overwrite: bool = False,
                   threads: int | None = None) -> CompanionResult:
    """Fit the action proposal on the latents of the bundle at ``bundle_dir`` and save it
    to ``<bundle>/proposal``; resumes an interrupted run. Seeds torch's global generator
    with ``seed``; ``threads``: torch's thread count while training (restored afterwards;
    None: as it is)."""
    with torch_threads(threads):
        t0 = time.perf_counter()
        model, parent_sha = parent_bundle(bundle_dir, data)
        out = proposal_dir(bundle_dir)
        work = start_companion(out, KIND, "action proposal", cfg, seed, data, parent_sha,
                               overwrite)
        z_all, c_ep = dataset_latents(model, data, work)
        torch.manual_seed(seed)
        ctx_dim = 0 if c_ep is None else c_ep.shape[1]
        nets = ProposalNets(model.latent_dim, data.action_dim, ctx_dim, cfg)
        low, high = model.action_low, model.action_high
        u_all = 2.0 * (data.actions - low) / (high - low) - 1.0
        z, u = torch.from_numpy(z_all), torch.from_numpy(u_all.astype(np.float32))
        c = None if c_ep is None else torch.from_numpy(c_ep)

        def step(it):
            ep, t, tg = data.sample_goals(cfg.batch_size)
            return nets.loss(z[ep, t], z[ep, tg], u[ep, t], None if c is None else c[ep])
        r = fit(KIND, nets, step, cfg.iterations, cfg.lr, work, progress=progress)
        return finish_companion(out, work, nets, PROPOSAL_FORMAT, cfg, seed, model, parent_sha,
                                data, r, t0, latent_dim=model.latent_dim, context_dim=ctx_dim)


def load_proposal(bundle_dir: str | Path, parent: dict):
    """The ``MixtureProposal`` stored beside the bundle at ``bundle_dir`` (whose config.json
    is ``parent``), or None where the bundle has none. A proposal that is there but
    incomplete, corrupt or of another model is refused (BundleError)."""
    bundle_dir = Path(bundle_dir)
    out = proposal_dir(bundle_dir)
    if not out.exists():
        return None
    short = short_env(parent.get("env_id", "ENV"))
    command = f"elast train-proposal {short} --data data/{short} --model {bundle_dir}"
    conf, state = read_companion(out, parent, bundle_dir, KIND, PROPOSAL_FORMAT,
                                 "action proposal", command)
    cfg = cfg_from_dict(ProposalCfg, conf["cfg"])
    nets = ProposalNets(conf["latent_dim"], conf["action_dim"], conf["context_dim"], cfg)
    load_state(nets, state, out)
    if conf["env_id"] != parent["env_id"]:
        raise BundleError(f"{out} is a proposal for {conf['env_id']}, its bundle is for "
                          f"{parent['env_id']}; retrain it with `{command} --overwrite`")
    return MixtureProposal(NumpyMLP(nets.state.net.numpy_layers()),
                           NumpyMLP(nets.goal.net.numpy_layers()), cfg.components,
                           np.asarray(conf["action_low"], np.float32),
                           np.asarray(conf["action_high"], np.float32), cfg.min_log_std)
