"""How well a parameterised block model's latent serves its dynamics, on dataset episodes.

    .venv/bin/python examples/context_latent_check.py models/BlockParam8 data/BlockParam8
    .venv/bin/python examples/context_latent_check.py models/BlockParam data/BlockParam

Reads a few shards of the dataset directly (not the whole dataset: BlockParam8's images are
6.4 GB in memory) and prints, for the bundle:

- the one-step ensemble-mean error over d_avg, split into free transitions (the block moved
  at least half as far as commanded) and blocked ones;
- how layout-free the latent is: a 5-nearest-neighbour regression from z to the block's
  position, fitted on three quarters of the episodes (all layouts mixed) and scored (R^2)
  on the rest. Near 1: the same position has about the same latent in every layout.
  Low: the latent of a position depends on the layout, and the dynamics must learn that
  dependence from the 16-d context vector alone;
- how much of the layouts' pixel variance the context autoencoder leaves unexplained
  (reconstruction error over that of the mean context image, every layout of the dataset).

docs/MODELS.md ("BlockParam8") quotes its output.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from sklearn.neighbors import KNeighborsRegressor

import envs
from training import load_bundle


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("model")
    p.add_argument("data")
    p.add_argument("--shards", default="0,7,13,21", help="comma list of shard indices")
    args = p.parse_args()
    torch.set_num_threads(1)
    model, data = load_bundle(args.model), Path(args.data)
    meta = json.loads((data / "meta.json").read_text())
    if not model.has_context:
        raise SystemExit(f"error: {args.model} is not a parameterised model")
    shards = [np.load(data / f"shard_{int(k):05d}.npz") for k in args.shards.split(",")]
    obs = np.concatenate([s["obs"] for s in shards])
    actions = np.concatenate([s["actions"] for s in shards])
    states = np.concatenate([s["states"] for s in shards])
    ctx_index = np.concatenate([s["context_index"] for s in shards])
    ctx_images = np.load(data / "contexts.npz")["context_images"]
    env = envs.make(meta["env_id"])
    max_step = env.unwrapped.cfg.max_step
    env.close()

    d_avg = model.calibration.d_avg
    z_all, free_err, blocked_err = [], [], []
    for e in range(len(obs)):
        m = model.bind_context(ctx_images[ctx_index[e]])
        z = m.encode(obs[e])
        z_all.append(z)
        err = np.linalg.norm(m.predict(z[:-1], actions[e]).mean(0) - z[1:], axis=-1) / d_avg
        moved = np.linalg.norm(np.diff(states[e, :, :2], axis=0), axis=-1)
        blocked = moved < 0.5 * np.linalg.norm(np.clip(actions[e], -1, 1), axis=-1) * max_step
        free_err += list(err[~blocked])
        blocked_err += list(err[blocked])
    z_all = np.stack(z_all)
    pos = states[..., :2]
    n = len(z_all)
    cut = int(0.75 * n)
    knn = KNeighborsRegressor(5).fit(z_all[:cut].reshape(-1, z_all.shape[-1]),
                                     pos[:cut].reshape(-1, 2))
    pred = knn.predict(z_all[cut:].reshape(-1, z_all.shape[-1]))
    y = pos[cut:].reshape(-1, 2)
    r2 = 1 - ((pred - y) ** 2).sum() / ((y - y.mean(0)) ** 2).sum()
    print(f"{args.model} on {n} episodes of {len(np.unique(ctx_index))} layouts "
          f"(encoder_context {model.encoder_context}):")
    print(f"  one-step error / d_avg: free {np.mean(free_err):.3f} (n={len(free_err)}), "
          f"blocked {np.mean(blocked_err):.3f} (n={len(blocked_err)})")
    print(f"  position from z across layouts (5-NN, held-out episodes): R^2 {r2:.3f}")
    with torch.no_grad():
        x = model._ctx_norm(torch.from_numpy(ctx_images))
        rec = model._ctx_ae.dec(model._ctx_ae.enc(x))
        left = ((rec - x) ** 2).sum() / ((x - x.mean(0, keepdim=True)) ** 2).sum()
    print(f"  context AE: {float(left):.3f} of the layouts' pixel variance left unexplained "
          f"({len(ctx_images)} layouts)")


if __name__ == "__main__":
    main()
