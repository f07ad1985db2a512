"""Batched latent rollouts and their gradients, for the trajectory-optimisation baselines.

A model may offer two optional methods beyond the LatentModel protocol (protocols.py,
``DifferentiableLatentModel``); a model without them still works here, more slowly:

- ``rollout(z0: (B, D), actions: (B, H, A)) -> (B, H + 1, D)``: ensemble-mean rollouts in
  one call (the trained model loops over H inside numpy, without per-step checks).
- ``predict_mean_vjp(z: (B, D), a: (B, A), g: (B, D)) -> (gz: (B, D), ga: (B, A))``: the
  vector-Jacobian product of the ensemble-mean prediction, for collocation's gradients.
- ``predict_with_vjp(z, a) -> (predict(z, a), vjp)``, ``vjp(g)`` as ``predict_mean_vjp(z, a,
  g)``: both from one forward pass (collocation needs both at every iteration).
"""

from __future__ import annotations

import numpy as np

from elast_ompl.protocols import LatentModel

__all__ = ["rollout_mean", "predict_mean", "predict_mean_vjp", "predict_mean_and_vjp"]


def predict_mean(model: LatentModel, z: np.ndarray, a: np.ndarray) -> np.ndarray:
    """(B, D) ensemble-mean next latent."""
    out = np.asarray(model.predict(z, a), np.float32)
    if not np.isfinite(out).all():
        raise FloatingPointError("the model's dynamics returned NaN/inf from finite inputs")
    return out.mean(0)


def rollout_mean(model: LatentModel, z0: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Ensemble-mean rollouts: z0 (D,) or (B, D), actions (B, H, A) -> (B, H + 1, D)."""
    actions = np.ascontiguousarray(actions, np.float32)
    b, h, _ = actions.shape
    z0 = np.broadcast_to(np.asarray(z0, np.float32), (b, int(model.latent_dim)))
    fn = getattr(model, "rollout", None)
    if fn is not None:
        out = np.asarray(fn(np.ascontiguousarray(z0), actions), np.float32)
        if not np.isfinite(out).all():
            raise FloatingPointError("the model's rollout returned NaN/inf from finite inputs")
        return out
    out = np.empty((b, h + 1, z0.shape[1]), np.float32)
    out[:, 0] = z0
    for t in range(h):
        out[:, t + 1] = predict_mean(model, out[:, t], actions[:, t])
    return out


def predict_mean_vjp(model: LatentModel, z: np.ndarray, a: np.ndarray, g: np.ndarray,
                     eps: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """g^T d mean(z, a) / d(z, a): the model's own VJP, else central differences."""
    fn = getattr(model, "predict_mean_vjp", None)
    if fn is not None:
        gz, ga = fn(z, a, g)
        return np.asarray(gz, np.float32), np.asarray(ga, np.float32)
    z, a, g = (np.asarray(x, np.float32) for x in (z, a, g))
    x = np.concatenate([z, a], 1)
    d = z.shape[1]
    gx = np.zeros_like(x)
    for j in range(x.shape[1]):  # one batched pair of calls per input dimension
        xp, xm = x.copy(), x.copy()
        xp[:, j] += eps
        xm[:, j] -= eps
        diff = predict_mean(model, xp[:, :d], xp[:, d:]) - predict_mean(model, xm[:, :d],
                                                                         xm[:, d:])
        gx[:, j] = np.einsum("bd,bd->b", g, diff) / (2 * eps)
    return gx[:, :d], gx[:, d:]


def predict_mean_and_vjp(model: LatentModel, z: np.ndarray, a: np.ndarray):
    """``(predict_mean(model, z, a), vjp)`` with ``vjp(g) = predict_mean_vjp(model, z, a, g)``:
    from one forward pass when the model offers ``predict_with_vjp``, else two calls."""
    fn = getattr(model, "predict_with_vjp", None)
    if fn is None:
        return predict_mean(model, z, a), lambda g: predict_mean_vjp(model, z, a, g)
    out, vjp = fn(z, a)
    out = np.asarray(out, np.float32)
    if not np.isfinite(out).all():
        raise FloatingPointError("the model's dynamics returned NaN/inf from finite inputs")

    def _vjp(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gz, ga = vjp(g)
        return np.asarray(gz, np.float32), np.asarray(ga, np.float32)

    return out.mean(0), _vjp
