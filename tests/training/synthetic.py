"""A tiny synthetic image dataset for training tests: a dot moving in an open square."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


def render_dot(pos: np.ndarray, size: int = 64, wall_x: float | None = None) -> np.ndarray:
    img = np.full((size, size, 3), 230, np.uint8)
    if wall_x is not None:
        c = int((wall_x + 1) / 2 * (size - 1))
        img[:, max(c - 1, 0):c + 2] = (60, 60, 60)
    px = np.clip(((pos + 1) / 2 * (size - 1)).round().astype(int), 2, size - 3)
    img[px[1] - 2:px[1] + 3, px[0] - 2:px[0] + 3] = (200, 30, 30)
    return img


def dot_position(images: np.ndarray) -> np.ndarray:
    """(B, 64, 64, 3) images of ``render_dot`` -> (B, 2) float32 dot positions in [-1, 1]:
    the true state, read back off the image (up to pixel rounding)."""
    red = (images[..., 0] == 200) & (images[..., 1] == 30)
    n = red.sum((1, 2))
    ys, xs = np.arange(images.shape[1]), np.arange(images.shape[2])
    px = np.stack([(red * xs[None, None]).sum((1, 2)), (red * ys[None, :, None]).sum((1, 2))], 1)
    return (px / n[:, None] / (images.shape[1] - 1) * 2 - 1).astype(np.float32)


def dot_dataset(n_episodes: int = 40, horizon: int = 10, seed: int = 0,
                n_contexts: int = 0) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    obs = np.empty((n_episodes, horizon + 1, 64, 64, 3), np.uint8)
    actions = rng.uniform(-1, 1, (n_episodes, horizon, 2)).astype(np.float32)
    ctx_index = rng.integers(0, n_contexts, n_episodes) if n_contexts else None
    ctx_params = rng.uniform(-0.5, 0.5, n_contexts) if n_contexts else None
    states = np.empty((n_episodes, horizon + 1, 2), np.float32)
    for i in range(n_episodes):
        p = rng.uniform(-0.8, 0.8, 2)
        wall = None if ctx_index is None else ctx_params[ctx_index[i]]
        for t in range(horizon + 1):
            obs[i, t] = render_dot(p, wall_x=wall)
            states[i, t] = p
            if t < horizon:
                p = np.clip(p + 0.1 * actions[i, t], -0.95, 0.95)
    ctx_images = None
    if n_contexts:
        ctx_images = np.stack([render_dot(np.array([5.0, 5.0]), wall_x=w) for w in ctx_params])
    return SimpleNamespace(obs=obs, actions=actions, states=states, context_index=ctx_index,
                           context_images=ctx_images, env_id="synthetic/Dot-v0",
                           meta={"env_id": "synthetic/Dot-v0", "seed": seed})
