"""One frozen config per component, and the two training profiles.

Profiles: ``paper`` follows appendix A.1.3 (encoder 5e4 iterations, dynamics and policy
5e5, density 1.5e5, batch 64); ``quick`` is the budget that trains every BlockS model in
minutes on a 2-core CPU while meeting the quality targets (docs/MODELS.md, "Training").
``baseline_profile`` gives the same budgets to the behavioural-cloning baselines: the
latent GCBC trains like the policy, the visual GCBC like the encoder.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

__all__ = [
    "EncoderCfg", "EnsembleCfg", "DensityCfg", "PolicyCfg", "VAECfg", "ContextAECfg",
    "TrainCfg", "profile", "GCBCCfg", "VisualGCBCCfg", "BASELINE_KINDS", "baseline_profile",
    "ProposalCfg", "proposal_profile",
]


@dataclass(frozen=True)
class EncoderCfg:
    """CPC encoder phi with the loss of appendix Eq. 5."""

    latent_dim: int = 16
    #: prediction horizon of the InfoNCE term. Larger k makes the latent more
    #: position-like but costs (k+1) image encodings per sample (what k=3 costs:
    #: docs/MODELS.md, "The Metaworld and cable tasks").
    k: int = 1
    #: weight K_h of the one-step consistency term. Too small: the forward model drifts from
    #: the encoder and the latent is not dynamics-consistent; too big: latents shrink together.
    k_h: float = 1.0
    #: K_h ramps from 0 to k_h over this many iterations; without the ramp the latent
    #: collapsed in the prototype (docs/SPEED.md "Prototype measurements").
    k_h_ramp: int = 200
    batch_size: int = 64
    #: contexts per batch for parameterised environments (appendix: 8 x 64 transitions).
    contexts_per_batch: int = 8
    iterations: int = 1500
    lr: float = 3e-4
    #: hidden layers of the forward model h_f used inside the loss.
    hidden: tuple[int, ...] = (64, 64, 64)


@dataclass(frozen=True)
class EnsembleCfg:
    """Dynamics ensemble H_f on frozen encoder latents; predicts z' - z."""

    n_members: int = 3
    #: three hidden layers of 64 (four with context, appendix A.1.1).
    hidden: tuple[int, ...] = (64, 64, 64)
    batch_size: int = 64
    iterations: int = 20000
    lr: float = 1e-3
    #: steps each training sample is rolled out open loop, every member from its own
    #: predictions, the loss averaged over the steps (1: the one-step loss of A.1.1). Longer
    #: rollouts train the members against the drift a plan's chained predictions build up,
    #: at about this many times the stage's cost.
    rollout_steps: int = 1


@dataclass(frozen=True)
class DensityCfg:
    """NCE transition density psi(z, z') on [z, z' - z] against Gaussian noise.

    The noise is centred on z plus the data's mean latent step, with ``noise_scale`` times
    the per-dimension std of the data's latent steps. Too narrow (about 1): noise and data
    overlap and psi cannot rank far pairs; too wide: the classifier learns only "near vs
    far" and misses walls. Scores are logit + log p_n (the density estimate proper).
    """

    hidden: tuple[int, ...] = (64, 64, 64)
    batch_size: int = 64
    #: noise samples per true transition (appendix: 64 per 64).
    noise_ratio: int = 1
    noise_scale: float = 2.5
    iterations: int = 20000
    lr: float = 1e-3


@dataclass(frozen=True)
class PolicyCfg:
    """One-step inverse model pi(a | z, z'), regressed on the data."""

    hidden: tuple[int, ...] = (64, 64, 64)
    batch_size: int = 64
    iterations: int = 20000
    lr: float = 1e-3


@dataclass(frozen=True)
class VAECfg:
    """beta-VAE ablation encoders (appendix D.1), same architecture and latent size."""

    latent_dim: int = 16
    beta: float = 1.0
    #: weight of the jointly trained forward model ("beta-VAE with dynamics"); 0 = plain.
    dynamics_weight: float = 0.0
    batch_size: int = 64
    iterations: int = 1500
    lr: float = 3e-4


@dataclass(frozen=True)
class ContextAECfg:
    """Convolutional autoencoder of the context image to a 16-d vector (appendix D.7)."""

    context_dim: int = 16
    batch_size: int = 32
    iterations: int = 1000
    lr: float = 1e-3


@dataclass(frozen=True)
class TrainCfg:
    """Everything one `elast train` run uses; stored in the bundle's config.json."""

    profile: str = "quick"
    seed: int = 0
    #: "cpc" (ELAST), "vae" or "vae_dyn" (appendix D.1 ablations).
    encoder_kind: str = "cpc"
    #: use the context autoencoder's vector as the dynamics/density/policy context
    #: (parameterised environments); the encoder always sees the context image.
    use_context_ae: bool = False
    #: how the encoder sees the context image (parameterised environments): "concat", the
    #: appendix's image and context image stacked on channels; or "difference", the image
    #: minus the context image (the scene without the agent), which leaves only the agent,
    #: so the latent cannot depend on the layout and the context reaches the models through
    #: the context-AE vector alone (docs/MODELS.md, BlockParam8).
    encoder_context: str = "concat"
    #: half width in pixels of the context-image window the dynamics, density and policy
    #: also read, centred on the agent as located from z (``ContextGlimpse``); 0: none.
    #: Parameterised environments only.
    context_glimpse: int = 0
    #: every this-many pixels of that window are read.
    glimpse_stride: int = 2
    encoder: EncoderCfg = field(default_factory=EncoderCfg)
    ensemble: EnsembleCfg = field(default_factory=EnsembleCfg)
    density: DensityCfg = field(default_factory=DensityCfg)
    policy: PolicyCfg = field(default_factory=PolicyCfg)
    vae: VAECfg = field(default_factory=VAECfg)
    context_ae: ContextAECfg = field(default_factory=ContextAECfg)
    #: latent bounds: the data's range widened by this fraction on each side.
    bounds_margin: float = 0.1
    #: tau_t and tau_e values calibrated (appendix Table 3's sets).
    tau_t_values: tuple[int, ...] = (1, 2, 3, 5)
    tau_e_values: tuple[int, ...] = (95, 98, 99)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainCfg":
        sub = {"encoder": EncoderCfg, "ensemble": EnsembleCfg, "density": DensityCfg,
               "policy": PolicyCfg, "vae": VAECfg, "context_ae": ContextAECfg}
        kw = {}
        for k, v in d.items():
            if k in sub:
                v = {kk: tuple(vv) if isinstance(vv, list) else vv for kk, vv in v.items()}
                kw[k] = sub[k](**v)
            elif isinstance(v, list):
                kw[k] = tuple(v)
            else:
                kw[k] = v
        return cls(**kw)


#: Per-environment departures from a profile, applied by ``profile(..., env_id=...)``
#: (``elast train`` passes the dataset's env). BlockParam8 (appendix D.7, 8 random
#: obstacles): with the image and context image stacked, the CPC latent of the same block
#: position differs from layout to layout, and no context input of the dynamics makes up
#: for it; the difference image makes the latent layout-free. But the 16-d context vector
#: still cannot say where eight obstacles lie, so the heads also read the context image's
#: window around the block (``context_glimpse``). The measurements behind both:
#: docs/MODELS.md ("BlockParam8").
ENV_TRAIN_OVERRIDES: dict[str, dict] = {
    "elast/BlockParam8-v0": {"encoder_context": "difference", "context_glimpse": 8},
    # PlanarArm: the same lesson, measured on its seed-0 model (docs/MODELS.md, "PlanarArm")
    "elast/PlanarArm-v0": {"encoder_context": "difference"},
}

#: Per-environment departures from the ``quick`` profile only (the ``paper`` profile's
#: budgets are larger already). Each is measured in docs/MODELS.md.
QUICK_OVERRIDES: dict[str, dict] = {
    # PlanarArm: ten times the quick budget for the dynamics ensemble and the policy (the
    # representation unchanged): a smaller one-step error and more validation cases
    # solved (docs/MODELS.md, "The arm tasks")
    "elast/PlanarArm-v0": {"ensemble": {"iterations": 200_000},
                           "policy": {"iterations": 200_000}},
}


def profile(name: str, *, seed: int = 0, encoder_kind: str = "cpc",
            use_context: bool = False, env_id: str | None = None) -> TrainCfg:
    """The ``quick`` or ``paper`` profile. Context environments get four hidden layers;
    ``env_id`` applies that environment's ``ENV_TRAIN_OVERRIDES``."""
    hidden = (64, 64, 64, 64) if use_context else (64, 64, 64)
    if name == "quick":
        cfg = TrainCfg(profile="quick")
    elif name == "paper":
        cfg = TrainCfg(
            profile="paper",
            encoder=EncoderCfg(iterations=50_000),
            ensemble=EnsembleCfg(iterations=500_000),
            density=DensityCfg(iterations=150_000, noise_ratio=1),
            policy=PolicyCfg(iterations=500_000),
            vae=VAECfg(iterations=50_000),
            context_ae=ContextAECfg(iterations=20_000),
        )
    elif name == "tiny":  # tests only
        cfg = TrainCfg(
            profile="tiny",
            encoder=EncoderCfg(iterations=30, batch_size=16, k_h_ramp=10, contexts_per_batch=2),
            ensemble=EnsembleCfg(iterations=200), density=DensityCfg(iterations=200),
            policy=PolicyCfg(iterations=200), vae=VAECfg(iterations=20, batch_size=16),
            context_ae=ContextAECfg(iterations=20, batch_size=4),
        )
    else:
        raise ValueError(f"unknown profile {name!r}; use 'quick' or 'paper'")
    if encoder_kind not in ("cpc", "vae", "vae_dyn"):
        raise ValueError(f"unknown encoder_kind {encoder_kind!r}: use cpc, vae or vae_dyn")
    vae = dataclasses.replace(cfg.vae, dynamics_weight=1.0 if encoder_kind == "vae_dyn" else 0.0)
    cfg = dataclasses.replace(
        cfg, seed=seed, encoder_kind=encoder_kind, use_context_ae=use_context, vae=vae,
        ensemble=dataclasses.replace(cfg.ensemble, hidden=hidden),
        density=dataclasses.replace(cfg.density, hidden=hidden),
        policy=dataclasses.replace(cfg.policy, hidden=hidden),
    )
    if name != "tiny" and env_id in ENV_TRAIN_OVERRIDES:
        cfg = apply_overrides(cfg, ENV_TRAIN_OVERRIDES[env_id])
    if name == "quick" and env_id in QUICK_OVERRIDES:
        cfg = apply_overrides(cfg, QUICK_OVERRIDES[env_id])
    return cfg


def apply_overrides(cfg: TrainCfg, overrides: dict) -> TrainCfg:
    """``cfg`` with ``overrides`` applied; a dict value updates that sub-config's fields
    (``{"policy": {"iterations": 100_000}}``), anything else replaces the field."""
    kw = {}
    for key, value in overrides.items():
        current = getattr(cfg, key)
        kw[key] = (dataclasses.replace(current, **value)
                   if isinstance(value, dict) and dataclasses.is_dataclass(current) else value)
    return dataclasses.replace(cfg, **kw)


# --- behavioural-cloning baselines (appendix C.3, C.7) ----------------------------------


@dataclass(frozen=True)
class GCBCCfg:
    """CPC-GCBC (appendix C.3): pi(a | z_t, z_goal[, c]) on a bundle's frozen CPC latents,
    regressed (MSE) on the data action a_t, with goals z_goal = z_{t+k}, k ~ U{1..T-t}."""

    #: four hidden layers of 64 (appendix C.3). Smaller nets underfit: for far goals a_t
    #: is a noisy function of (z_t, z_goal), and the net falls back to the mean action.
    hidden: tuple[int, ...] = (64, 64, 64, 64)
    #: too small: noisy gradients on those noisy targets; too big: fewer updates per second.
    batch_size: int = 64
    #: the policy's budget. Too few: still close to the mean action; far more than the
    #: data's (start, goal) pairs support: overfits the training trajectories.
    iterations: int = 20000
    #: the policy's rate; too big: the MSE oscillates, too small: needs more iterations.
    lr: float = 1e-3


@dataclass(frozen=True)
class VisualGCBCCfg:
    """Visual GCBC (appendix C.7): the Table 2 CNN on [image, goal image(, context image)]
    stacked as channels, regressed (MSE) on a_t, goals sampled as for GCBCCfg."""

    #: samples per step; each costs two (three with context) images through the CNN, so
    #: an iteration costs about an encoder iteration at k=1.
    batch_size: int = 64
    #: the encoder's budget: the CNN must learn from pixels what the latent GCBC gets from
    #: the encoder. Too few: it predicts about the mean action.
    iterations: int = 1500
    #: the encoder's rate; a CNN on raw pixels is less forgiving of a big rate than an MLP.
    lr: float = 3e-4


#: the baselines' names in configs, on disk (``<bundle>/baselines/<kind>/``) and in the CLI.
BASELINE_KINDS = ("gcbc", "visual_gcbc")


def baseline_profile(name: str, kind: str) -> GCBCCfg | VisualGCBCCfg:
    """The ``quick``, ``paper`` (or test-only ``tiny``) config of baseline ``kind``."""
    if kind not in BASELINE_KINDS:
        raise ValueError(f"unknown baseline kind {kind!r}; use one of {BASELINE_KINDS}")
    train = profile(name)  # the budgets of the policy and the encoder of the same profile
    if kind == "gcbc":
        return GCBCCfg(batch_size=train.policy.batch_size, iterations=train.policy.iterations,
                       lr=train.policy.lr)
    return VisualGCBCCfg(batch_size=train.encoder.batch_size,
                         iterations=train.encoder.iterations, lr=train.encoder.lr)


# --- the learned action proposal (ELAST's expansion actions) -----------------------------


@dataclass(frozen=True)
class ProposalCfg:
    """The action proposal (``training.proposal``): mixture density networks p(a | z[, c])
    and p(a | z, z_goal[, c]) over the data's actions, by maximum likelihood on a bundle's
    frozen latents; goals z_goal = z_{t+k}, k ~ U{1..T-t}, as for GCBC."""

    #: hidden layers of each net; the size of the policy's, so a batch of samples costs
    #: about one ensemble member's forward pass.
    hidden: tuple[int, ...] = (64, 64, 64)
    #: Gaussian components. Too few: a data policy with several modes (press, hold, lift)
    #: is blurred into the space between them; too many: more output per sample, no gain.
    components: int = 8
    #: floor of a component's log standard deviation in the normalised action box
    #: [-1, 1]: saturated data actions (exactly at a bound) would otherwise drive it to
    #: -inf and the likelihood to +inf.
    min_log_std: float = -5.0
    batch_size: int = 256
    #: the seconds the quick profile's iterations take: docs/MODELS.md, "Training".
    iterations: int = 20000
    lr: float = 1e-3


def proposal_profile(name: str) -> ProposalCfg:
    """The ``quick``, ``paper`` (or test-only ``tiny``) action-proposal config."""
    if name == "tiny":
        return ProposalCfg(iterations=300, batch_size=64)
    if name not in ("quick", "paper"):
        raise ValueError(f"unknown profile {name!r}; use 'quick' or 'paper'")
    return ProposalCfg(iterations=20000 if name == "quick" else 100_000)
