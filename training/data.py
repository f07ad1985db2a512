"""Training data: the arrays of a collected dataset, and batch samplers over them.

Any object with the attributes of ``envs.dataset.Dataset`` works (``obs``, ``actions``,
``context_index``, ``context_images``, ``meta``); training never imports ``envs``.
All sampling draws from torch's global RNG, which the fit loop checkpoints, so a resumed
run draws the same batches as an uninterrupted one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["TrainingData", "as_training_data"]


@dataclass(frozen=True)
class TrainingData:
    """obs: (N, T+1, H, W, 3) uint8; actions: (N, T, A) float32; context_index: (N,) int64
    or None; context_images: (C, H, W, 3) uint8 or None."""

    obs: np.ndarray
    actions: np.ndarray
    context_index: np.ndarray | None = None
    context_images: np.ndarray | None = None
    env_id: str = ""
    fingerprint: dict | None = None
    env_cfg: dict | None = None
    """The environment settings the data was collected with (the dataset's ``env_cfg``);
    written into the bundle's fingerprint.json, kept out of ``fingerprint`` so that runs
    stamped before it resume."""

    @property
    def n_episodes(self) -> int:
        return self.obs.shape[0]

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[2]

    @property
    def has_context(self) -> bool:
        return self.context_images is not None

    def mean_image(self, max_frames: int = 20000) -> np.ndarray:
        """(H, W, 3) float32 mean frame (over a strided subset for big datasets)."""
        flat = self.obs.reshape(-1, *self.obs.shape[2:])
        stride = max(1, len(flat) // max_frames)
        return flat[::stride].mean(0, dtype=np.float64).astype(np.float32)

    def pixel_std(self, mean_image: np.ndarray, max_frames: int = 2000) -> float:
        """Std of (frame - mean frame) over all pixels, in [0, 1] units."""
        flat = self.obs.reshape(-1, *self.obs.shape[2:])
        stride = max(1, len(flat) // max_frames)
        return float((flat[::stride] / 255.0 - mean_image / 255.0).std())

    def mean_context_image(self) -> np.ndarray | None:
        if self.context_images is None:
            return None
        return self.context_images.mean(0, dtype=np.float64).astype(np.float32)

    def context_pixel_std(self) -> float:
        """Std of (context image - mean context image) in [0, 1] units; 1 without context."""
        if self.context_images is None:
            return 1.0
        return float((self.context_images / 255.0 - self.mean_context_image() / 255.0).std())

    # --- batch samplers ---------------------------------------------------------------
    def sample_windows(self, batch: int, k: int, contexts_per_batch: int = 1):
        """(episode, t) index arrays of ``batch`` windows of k+1 frames, and context group
        ids. With context, ``contexts_per_batch`` contexts x ``batch`` windows each, so
        InfoNCE negatives share the context (appendix Eq. 5)."""
        n, T = self.n_episodes, self.horizon
        if self.context_index is None or contexts_per_batch <= 1:
            ep = torch.randint(0, n, (batch,)).numpy()
            groups = None
        else:
            ctx_ids = np.unique(self.context_index)
            pick = ctx_ids[torch.randperm(len(ctx_ids))[:contexts_per_batch].numpy()]
            eps, grp = [], []
            for g, c in enumerate(pick):
                members = np.flatnonzero(self.context_index == c)
                eps.append(members[torch.randint(0, len(members), (batch,)).numpy()])
                grp.append(np.full(batch, g))
            ep, groups = np.concatenate(eps), np.concatenate(grp)
        t = torch.randint(0, T - k + 1, (len(ep),)).numpy()
        return ep, t, groups

    def sample_goals(self, batch: int):
        """(episode, t, t_goal) index arrays of ``batch`` samples with a future goal of the
        same trajectory: t ~ U{0..T-1}, t_goal = t + k with k ~ U{1..T-t} (appendix C.3)."""
        n, T = self.n_episodes, self.horizon
        ep = torch.randint(0, n, (batch,)).numpy()
        t = torch.randint(0, T, (batch,))
        k = 1 + (torch.rand(batch) * (T - t)).long().clamp_(max=T - t - 1)
        return ep, t.numpy(), (t + k).numpy()

    def windows(self, ep: np.ndarray, t: np.ndarray, k: int):
        """Images (B, k+1, H, W, 3) uint8 and actions (B, k, A) of the given windows."""
        steps = t[:, None] + np.arange(k + 1)[None]
        imgs = self.obs[ep[:, None], steps]
        acts = self.actions[ep[:, None], steps[:, :-1]]
        return imgs, acts

    def context_of(self, ep: np.ndarray) -> np.ndarray | None:
        """Context images (B, H, W, 3) of episodes, or None."""
        if self.context_index is None:
            return None
        return self.context_images[self.context_index[ep]]


def as_training_data(ds) -> TrainingData:
    """Wrap a loaded dataset (duck-typed ``envs.dataset.Dataset``) and validate it."""
    obs = np.asarray(ds.obs)
    actions = np.asarray(ds.actions, dtype=np.float32)
    if obs.dtype != np.uint8 or obs.ndim != 5 or obs.shape[-1] != 3:
        raise ValueError(f"dataset obs must be (N, T+1, H, W, 3) uint8, got {obs.shape} "
                         f"{obs.dtype}; recollect it with `elast collect`")
    if actions.ndim != 3 or actions.shape[:2] != (obs.shape[0], obs.shape[1] - 1):
        raise ValueError(f"dataset actions {actions.shape} do not match obs {obs.shape}: "
                         "expected (N, T, A)")
    if not np.isfinite(actions).all():
        raise ValueError("dataset actions contain NaN or inf; recollect the dataset")
    ci = getattr(ds, "context_index", None)
    cimg = getattr(ds, "context_images", None)
    meta = dict(getattr(ds, "meta", {}) or {})
    fp = {k: meta[k] for k in ("env_id", "seed", "episodes", "n_episodes", "horizon",
                               "shards", "format_version") if k in meta}
    return TrainingData(obs, actions, None if ci is None else np.asarray(ci),
                        None if cimg is None else np.asarray(cimg),
                        env_id=str(getattr(ds, "env_id", meta.get("env_id", ""))),
                        fingerprint=fp, env_cfg=meta.get("env_cfg"))
