"""Where ELAST's expansion actions come from (``ElastCfg.action_sampler``).

The paper draws every expansion's action uniformly from the action box. Where the useful
actions are a thin set (close the gripper on a handle, then swing) uniform sampling rarely
hits them, and on datasets whose actions are far from uniform it spends most expansions
where the model has never seen an action. A learned *action proposal* draws instead from
the data's own action distribution given the latent state (``learned``) or the state and
the latent goal (``learned_goal``); a fraction of uniform draws stays in the mix so the
tree keeps exploring (``ElastCfg.proposal_uniform_fraction``).

A proposal is any object with ``goal_conditioned`` and a reparameterised draw
``transform(z, noise, z_goal=None) -> (B, A)``: uniform noise in [0, 1)^(1 + 2A) in, actions
inside the bounds out (``training.proposal.MixtureProposal``: a Gaussian mixture whose
weights, means and scales are a network's output; column 0 picks the component, the others
make the Gaussian draws). A model offers one as ``model.action_proposal``.

Because a draw is a deterministic function of uniform noise, OMPL's stock planners get the
same proposals with no sampler of their own (their Python bindings take none): the
problem's control space becomes that noise box, OMPL samples it uniformly, and the state
propagator maps each control to its action (``ProposalControls``). Paths carry the noise;
``ProposalControls.noise`` is an inverse, so ELAST's own paths are written in it too.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["ActionProposal", "ProposalControls", "check_proposal", "proposal_of", "noise_dim"]


def noise_dim(action_dim: int) -> int:
    """Uniform numbers per reparameterised draw: one for the branch and component, two per
    action dimension (a Box-Muller pair)."""
    return 1 + 2 * int(action_dim)


@runtime_checkable
class ActionProposal(Protocol):
    #: whether ``transform`` reads ``z_goal`` (the ``learned_goal`` sampler needs it)
    goal_conditioned: bool

    def transform(self, z: np.ndarray, noise: np.ndarray,
                  z_goal: np.ndarray | None = None) -> np.ndarray:
        """z (B, D), noise (B, 1 + 2A) uniform in [0, 1) [, z_goal (D,)] -> (B, A) float32
        actions inside the bounds: a draw from the proposal given z."""
        ...


def proposal_of(model, sampler: str) -> ActionProposal | None:
    """The proposal ``sampler`` ("uniform", "learned", "learned_goal") draws from: None for
    uniform; the model's ``action_proposal`` otherwise, or a ValueError that says how to get
    one."""
    if sampler == "uniform":
        return None
    prop = getattr(model, "action_proposal", None)
    if prop is None and getattr(model, "stored_action_proposal", None) is not None:
        raise ValueError(f"action_sampler={sampler!r}: the model's action proposal reads the "
                         "context, and no context image is bound: bind_context(image) first")
    return _checked(model, prop, sampler)


def check_proposal(model, sampler: str) -> None:
    """Refuse, before any planning, a model that cannot serve ``sampler``: what
    ``proposal_of`` would refuse, except that a parameterised model's proposal counts
    before its context is bound (it is bound per episode)."""
    if sampler != "uniform":
        stored = getattr(model, "stored_action_proposal", None)
        _checked(model, stored if stored is not None else getattr(model, "action_proposal",
                                                                     None), sampler)


def _checked(model, prop, sampler: str) -> ActionProposal:
    why = getattr(model, "action_proposal_error", None)
    if prop is None and why:
        raise ValueError(f"action_sampler={sampler!r} needs the model's action proposal, "
                         f"which did not load: {why}")
    if prop is None:
        raise ValueError(
            f"action_sampler={sampler!r} needs a model with a learned action proposal, and "
            f"this one has none (a bundle trained before proposals existed): train one with "
            f"`elast train-proposal ENV --model DIR --data DIR`, or plan with "
            f"action_sampler='uniform' (--action-sampler uniform)")
    if sampler == "learned_goal" and not prop.goal_conditioned:
        raise ValueError("action_sampler='learned_goal' needs a goal-conditioned proposal; "
                         "this model's is conditioned on the state only: use 'learned'")
    return prop


class ProposalControls:
    """Actions as a function of uniform noise: the proposal, mixed with uniform draws.

    A control u in [0, 1)^(1 + 2A) is a uniform action (low + span * u[1:1+A]) when
    u[0] < ``uniform_fraction``, else the proposal's draw with u[0] rescaled to [0, 1).

    Args:
        proposal: an ActionProposal.
        action_low, action_high: (A,) bounds.
        uniform_fraction: ``ElastCfg.proposal_uniform_fraction``.
        z_goal: (D,) the goal the ``learned_goal`` sampler conditions on, else None.
    """

    def __init__(self, proposal: ActionProposal, action_low: np.ndarray,
                 action_high: np.ndarray, uniform_fraction: float,
                 z_goal: np.ndarray | None = None):
        self.proposal = proposal
        self.low = np.asarray(action_low, np.float64)
        self.span = np.asarray(action_high, np.float64) - self.low
        self.action_dim = int(self.low.shape[0])
        self.dim = noise_dim(self.action_dim)
        self.frac = float(uniform_fraction)
        self.z_goal = z_goal
        if self.frac <= 0 and getattr(proposal, "inverse", None) is None:
            # ``noise`` could not write a path's actions as controls (ELAST's OMPL paths)
            raise ValueError("proposal_uniform_fraction = 0 needs a proposal with an "
                             "``inverse`` (a path's actions are written as its noise), and "
                             "this one has none; use a fraction above 0")

    @classmethod
    def for_cfg(cls, model, cfg, z_goal: np.ndarray) -> ProposalControls | None:
        """The coding of ``cfg.action_sampler`` for ``model`` (None for uniform)."""
        prop = proposal_of(model, cfg.action_sampler)
        if prop is None:
            return None
        return cls(prop, model.action_low, model.action_high, cfg.proposal_uniform_fraction,
                   np.asarray(z_goal, np.float32) if cfg.action_sampler == "learned_goal"
                   else None)

    def actions(self, z: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """z (B, D), noise (B, 1 + 2A) in [0, 1] -> (B, A) float32 actions."""
        noise = np.asarray(noise, np.float64)
        a = self.action_dim
        uni = noise[:, :1] < self.frac
        flat = (self.low + self.span * noise[:, 1:1 + a]).astype(np.float32)
        if self.frac >= 1.0:
            return flat
        # the proposal draws for every row and the uniform ones replace theirs: one
        # network call on the whole batch is cheaper than splitting it
        rest = noise.copy()
        if self.frac > 0:
            np.clip((rest[:, 0] - self.frac) / (1.0 - self.frac), 0.0, 1.0 - 1e-12,
                    out=rest[:, 0])
        drawn = self.proposal.transform(z, rest, self.z_goal)
        return np.where(uni, flat, drawn)

    def noise(self, z: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """An inverse of ``actions``: (B, 1 + 2A) noise that ``actions(z, .)`` maps back to
        ``actions`` (through the uniform branch; it exists whenever uniform_fraction > 0,
        else through the proposal's own ``inverse``)."""
        actions = np.asarray(actions, np.float64)
        b, a = actions.shape
        if self.frac > 0:
            u = np.full((b, self.dim), 0.5)
            u[:, 0] = self.frac / 2
            u[:, 1:1 + a] = np.clip((actions - self.low) / self.span, 0.0, 1.0)
            return u
        return self.proposal.inverse(np.asarray(z, np.float32), actions.astype(np.float32),
                                     self.z_goal)
