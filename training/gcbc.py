"""Goal-conditioned behavioural cloning: the CPC-GCBC and visual GCBC baselines.

CPC-GCBC (appendix C.3) regresses the data action a_t on [z_t, z_goal(, c)], the latents
of a trained bundle's encoder; visual GCBC (appendix C.7) regresses it on the current and
goal image through the Table 2 CNN. Goals are future frames of the same trajectory,
t_goal = t + k with k ~ U{1..T-t}. Each is stored beside its bundle::

    <bundle>/baselines/<kind>/   kind: gcbc or visual_gcbc
        config.json     format, kind, env id, config, seed, sha256 of weights.pt and the
                        parent bundle's weights_sha256 (a baseline of another encoder is
                        refused at load)
        weights.pt      the net's state dict
        metrics/*.csv   per-step training metrics

Training resumes from ``<kind>/.work`` after an interruption; ``config.json`` is written
last. Quick start::

    from training import load_bundle, load_goal_policy
    model = load_bundle("models/BlockS")
    pi = load_goal_policy("models/BlockS", "gcbc")
    a = pi.act(model.encode(images), model.encode(goal_images))    # (B, A) float32
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import torch

from training.bundle import BundleError
from training.companions import (
    CompanionResult,
    cfg_from_dict,
    dataset_latents,
    finish_companion,
    load_state,
    parent_bundle,
    read_baseline,
    start_companion,
)
from training.config import BASELINE_KINDS, GCBCCfg, VisualGCBCCfg
from training.data import TrainingData
from training.fit import fit, torch_threads
from training.models import GCBCPolicy, VisualGCBCPolicy
from training.runtime import NumpyMLP, check_batch, check_images, check_out

__all__ = ["BASELINE_FORMAT", "BaselineResult", "LatentGoalPolicy", "VisualGoalPolicy",
           "baseline_dir", "train_gcbc", "train_visual_gcbc", "load_goal_policy"]

log = logging.getLogger(__name__)

BASELINE_FORMAT = "elast-baseline/1"


#: what a baseline's training returns (kind, out_dir, seconds, iterations, resumed_from,
#: final_metrics)
BaselineResult = CompanionResult


def baseline_dir(bundle_dir: str | Path, kind: str) -> Path:
    """``<bundle>/baselines/<kind>``."""
    if kind not in BASELINE_KINDS:
        raise ValueError(f"unknown baseline kind {kind!r}; use one of {BASELINE_KINDS}")
    return Path(bundle_dir) / "baselines" / kind


# --- runtime ----------------------------------------------------------------------------
class _GoalPolicy:
    """What both baselines share: bounds, the context contract, the output checks."""

    kind: str

    def __init__(self, *, env_id: str, action_low: np.ndarray, action_high: np.ndarray,
                 has_context: bool):
        self.env_id = env_id
        self.action_low = np.asarray(action_low, np.float32)
        self.action_high = np.asarray(action_high, np.float32)
        self.action_dim = int(self.action_low.shape[0])
        self.has_context = has_context

    def _check_context(self, context, how: str) -> None:
        if self.has_context and context is None:
            raise BundleError(f"the {self.kind} baseline for {self.env_id} is conditioned on "
                              f"the context: pass {how}")
        if not self.has_context and context is not None:
            raise BundleError(f"the {self.kind} baseline for {self.env_id} takes no context; "
                              "pass None")

    def _clip(self, a: np.ndarray) -> np.ndarray:
        return check_out(f"{self.kind} baseline", np.clip(
            a, self.action_low, self.action_high).astype(np.float32))


class LatentGoalPolicy(_GoalPolicy):
    """CPC-GCBC behind one verb, a numpy forward pass. Build it with ``load_goal_policy``."""

    kind = "gcbc"

    def __init__(self, net: NumpyMLP, *, latent_dim: int, context_dim: int, **kw):
        super().__init__(has_context=context_dim > 0, **kw)
        self._net = net
        self.latent_dim, self.context_dim = latent_dim, context_dim

    def act(self, z: np.ndarray, z_goal: np.ndarray,
            context: np.ndarray | None = None) -> np.ndarray:
        """z, z_goal: (B, D) float32 bundle latents; context: (B, C) context vectors
        (``model.bind_context(img).context_vector``) for a parameterised environment, else
        None -> (B, A) float32 actions clipped to the action bounds."""
        z = check_batch("z", z, self.latent_dim)
        z_goal = check_batch("z_goal", z_goal, self.latent_dim)
        self._check_context(context, f"context (B, {self.context_dim}): the bound model's "
                                     "context_vector for each row")
        parts = [z, z_goal]
        if context is not None:
            parts.append(check_batch("context", context, self.context_dim))
        if len({len(p) for p in parts}) != 1:
            raise ValueError(f"batch sizes differ: {[len(p) for p in parts]}")
        return self._clip(self._net(np.concatenate(parts, axis=1)))


class VisualGoalPolicy(_GoalPolicy):
    """Visual GCBC behind one verb (the torch CNN). Build it with ``load_goal_policy``."""

    kind = "visual_gcbc"

    def __init__(self, net: VisualGCBCPolicy, **kw):
        super().__init__(has_context=net.has_context, **kw)
        self._net = net.eval()

    def act(self, images: np.ndarray, goal_images: np.ndarray,
            context_images: np.ndarray | None = None, batch_size: int = 256) -> np.ndarray:
        """images, goal_images, context_images: (B, 64, 64, 3) uint8 (context images for a
        parameterised environment only) -> (B, A) float32 actions clipped to the bounds."""
        imgs = [check_images(images, "images"), check_images(goal_images, "goal_images")]
        self._check_context(context_images, "context_images (B, 64, 64, 3) uint8: the scene "
                                            "without the agent")
        if context_images is not None:
            imgs.append(check_images(context_images, "context_images"))
        if len({len(x) for x in imgs}) != 1:
            raise ValueError(f"batch sizes differ: {[len(x) for x in imgs]}")
        out = [np.zeros((0, self.action_dim), np.float32)]
        with torch.no_grad():
            for i in range(0, len(imgs[0]), batch_size):
                out.append(self._net(*(torch.from_numpy(x[i:i + batch_size])
                                       for x in imgs)).numpy())
        return self._clip(np.concatenate(out))


# --- training ---------------------------------------------------------------------------
def train_gcbc(data: TrainingData, bundle_dir: str | Path, cfg: GCBCCfg, *, seed: int = 0,
               progress: bool = True, overwrite: bool = False,
               threads: int | None = None) -> BaselineResult:
    """Train CPC-GCBC on the latents of the bundle at ``bundle_dir`` (appendix C.3) and
    save it to ``<bundle>/baselines/gcbc``; resumes an interrupted run. Seeds torch's
    global generator with ``seed``; ``threads``: torch's thread count while training
    (restored afterwards; None: as it is)."""
    with torch_threads(threads):
        t0 = time.perf_counter()
        model, parent_sha = parent_bundle(bundle_dir, data)
        out = baseline_dir(bundle_dir, "gcbc")
        work = start_companion(out, "gcbc", "gcbc baseline", cfg, seed, data, parent_sha,
                               overwrite)
        z_all, c_ep = dataset_latents(model, data, work)
        torch.manual_seed(seed)
        net = GCBCPolicy(cfg, model.latent_dim, data.action_dim,
                         0 if c_ep is None else c_ep.shape[1])
        z, a = torch.from_numpy(z_all), torch.from_numpy(data.actions)
        c = None if c_ep is None else torch.from_numpy(c_ep)

        def step(it):
            ep, t, tg = data.sample_goals(cfg.batch_size)
            return net.loss(z[ep, t], z[ep, tg], a[ep, t], None if c is None else c[ep])
        r = fit("gcbc", net, step, cfg.iterations, cfg.lr, work, progress=progress)
        return finish_companion(out, work, net, BASELINE_FORMAT, cfg, seed, model, parent_sha,
                                data, r, t0, latent_dim=model.latent_dim,
                                context_dim=0 if c is None else c.shape[1])


def train_visual_gcbc(data: TrainingData, bundle_dir: str | Path, cfg: VisualGCBCCfg, *,
                      seed: int = 0, progress: bool = True, overwrite: bool = False,
                      threads: int | None = None) -> BaselineResult:
    """Train visual GCBC on the images (appendix C.7) and save it to
    ``<bundle>/baselines/visual_gcbc``; resumes an interrupted run. The bundle supplies
    the action bounds and the identity the baseline is stored under. ``seed`` and
    ``threads`` as for ``train_gcbc``."""
    with torch_threads(threads):
        t0 = time.perf_counter()
        model, parent_sha = parent_bundle(bundle_dir, data)
        out = baseline_dir(bundle_dir, "visual_gcbc")
        work = start_companion(out, "visual_gcbc", "visual_gcbc baseline", cfg, seed, data,
                               parent_sha, overwrite)
        torch.manual_seed(seed)
        mean = data.mean_image()
        net = VisualGCBCPolicy(data.action_dim, mean, data.pixel_std(mean),
                               data.mean_context_image(), data.context_pixel_std())
        net = net.to(memory_format=torch.channels_last)
        a = torch.from_numpy(data.actions)

        def step(it):
            ep, t, tg = data.sample_goals(cfg.batch_size)
            ctx = data.context_of(ep)
            return net.loss(torch.from_numpy(data.obs[ep, t]), torch.from_numpy(data.obs[ep, tg]),
                            a[ep, t], None if ctx is None else torch.from_numpy(ctx))
        r = fit("visual_gcbc", net, step, cfg.iterations, cfg.lr, work, progress=progress)
        return finish_companion(out, work, net, BASELINE_FORMAT, cfg, seed, model, parent_sha,
                                data, r, t0)


# --- loading ----------------------------------------------------------------------------
def load_goal_policy(bundle_dir: str | Path, kind: str,
                     env_id: str | None = None) -> LatentGoalPolicy | VisualGoalPolicy:
    """The ``kind`` ("gcbc" or "visual_gcbc") baseline stored beside the bundle at
    ``bundle_dir``; refuses one trained on another bundle, or for another ``env_id``."""
    baseline_dir(bundle_dir, kind)  # an unknown kind is refused here
    out, conf, state = read_baseline(bundle_dir, kind, BASELINE_FORMAT, f"{kind} baseline",
                                     env_id)
    kw = dict(env_id=conf["env_id"], action_low=np.asarray(conf["action_low"], np.float32),
              action_high=np.asarray(conf["action_high"], np.float32))
    if kind == "gcbc":
        cfg = cfg_from_dict(GCBCCfg, conf["cfg"])
        net = GCBCPolicy(cfg, conf["latent_dim"], conf["action_dim"], conf["context_dim"])
        load_state(net, state, out)
        return LatentGoalPolicy(NumpyMLP(net.net.numpy_layers()),
                                latent_dim=conf["latent_dim"],
                                context_dim=conf["context_dim"], **kw)
    h, w, ch = (state["normaliser.mean"].shape[i] for i in (2, 3, 1))
    blank = np.zeros((h, w, ch), np.float32)
    net = VisualGCBCPolicy(conf["action_dim"], blank,
                           context_mean_image=blank if conf["has_context"] else None)
    load_state(net, state, out)
    return VisualGoalPolicy(net, **kw)
