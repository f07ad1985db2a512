"""How much a parameterised block model's dynamics can learn about the obstacles, from
which context input, on layouts it has not seen.

    .venv/bin/python examples/context_dynamics_probe.py models/BlockParam8 data/BlockParam8

Encodes the episodes of the first ``--shards`` shards with the bundle's encoder (frozen),
splits them by layout (a fifth of the layouts held out), and fits one-step MLPs
z, a[, context] -> z' - z of the bundle's size (4 x 64, 20000 Adam steps of 64) with
four context inputs: none, the bundle's 16-d context-AE vector, the true obstacle
parameters (8 rectangles x 5 numbers, in the layout's own order), and the context image's
window around the agent (``training.models.ContextGlimpse``, half width ``--radius`` 8 px,
every ``--stride`` 2nd pixel, its locator fitted here on the training layouts' images: what
``context_glimpse`` gives the heads). The agent's own first two state numbers (the block's
position, the arm's joints) tell a blocked step: it moved less than half as far as commanded.
It prints the one-step
error over d_avg on free transitions (the block moved at least half as far as commanded)
and on blocked ones, for the training layouts and for the held-out layouts.

What to read from it: if a context input lowers the blocked error on held-out layouts far
below the no-context error, the dynamics can learn where obstacles are from it; if the
training-layout error drops but the held-out one does not, the MLP memorises layouts.
docs/MODELS.md ("BlockParam8") quotes its output.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

import envs
from training import load_bundle
from training.models import ContextGlimpse


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("model")
    p.add_argument("data")
    p.add_argument("--shards", type=int, default=60, help="first N shards of the dataset")
    p.add_argument("--iterations", type=int, default=20000)
    p.add_argument("--radius", type=int, default=8, help="the window's half width (px)")
    p.add_argument("--stride", type=int, default=2, help="every stride-th pixel of it")
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model, data = load_bundle(args.model), Path(args.data)
    if not model.has_context:
        raise SystemExit(f"error: {args.model} is not a parameterised model")
    meta = json.loads((data / "meta.json").read_text())
    env = envs.make(meta["env_id"])
    max_step = env.unwrapped.cfg.max_step
    env.close()
    ctx = np.load(data / "contexts.npz")
    ctx_images, ctx_params = ctx["context_images"], ctx["context_params"]

    t0 = time.perf_counter()
    z_eps, a_eps, blocked_eps, layout, pix_eps = [], [], [], [], []
    glimpse = ContextGlimpse(model.latent_dim, radius=args.radius, stride=args.stride)
    for k in range(args.shards):
        s = np.load(data / f"shard_{k:05d}.npz")
        for ci in np.unique(s["context_index"]):
            eps = np.flatnonzero(s["context_index"] == ci)
            bound = model.bind_context(ctx_images[ci])
            obs = s["obs"][eps]
            n, t1 = obs.shape[:2]
            z_eps.append(bound.encode(obs.reshape(-1, *obs.shape[2:])).reshape(n, t1, -1))
            acts = s["actions"][eps]
            a_eps.append(acts)
            moved = np.linalg.norm(np.diff(s["states"][eps][:, :, :2], axis=1), axis=-1)
            blocked_eps.append(moved < 0.5 * max_step * np.linalg.norm(np.clip(acts, -1, 1),
                                                                       axis=-1))
            layout.append(np.full(n, ci))
            px, ok = glimpse.agent_pixels(obs.reshape(-1, *obs.shape[2:]), ctx_images[ci])
            pix_eps.append(np.where(ok[:, None], px, np.nan).reshape(n, t1, 2))
    z_eps, a_eps, blocked_eps, layout, pix_eps = map(
        np.concatenate, (z_eps, a_eps, blocked_eps, layout, pix_eps))
    n, t1, d = z_eps.shape
    d_avg = model.calibration.d_avg
    print(f"{args.model}: {n} episodes of {len(np.unique(layout))} layouts encoded in "
          f"{time.perf_counter() - t0:.0f} s; blocked transitions {blocked_eps.mean():.3f}")

    with torch.no_grad():
        ae_vec = model._ctx_ae(model._ctx_norm(torch.from_numpy(ctx_images))).numpy()
    rng = np.random.default_rng(0)
    layouts = np.unique(layout)
    held = np.isin(layout, rng.choice(layouts, len(layouts) // 5, replace=False))

    zt, pt = z_eps[~held].reshape(-1, d), pix_eps[~held].reshape(-1, 2)
    found = np.isfinite(pt).all(1)  # frames where the block was seen
    rms = glimpse.fit(zt[found], pt[found])
    grey = glimpse.padded_grey(ctx_images)
    print(f"  glimpse locator (training layouts): rms {rms:.2f} px")

    def split(sel):
        z0 = z_eps[sel, :-1].reshape(-1, d)
        lay = np.repeat(layout[sel], t1 - 1)
        return {"z": torch.from_numpy(z0),
                "window": torch.from_numpy(glimpse.features(z0, grey, lay)),
                "dz": torch.from_numpy(z_eps[sel, 1:].reshape(-1, d) - z0),
                "a": torch.from_numpy(a_eps[sel].reshape(-1, a_eps.shape[-1]).astype(np.float32)),
                "layout": torch.from_numpy(np.repeat(layout[sel], t1 - 1)),
                "blocked": torch.from_numpy(blocked_eps[sel].reshape(-1))}
    parts = {"training layouts": split(~held), "held-out layouts": split(held)}

    def fit(name: str, table: np.ndarray | None, window: bool = False) -> None:
        tab = None if table is None else torch.from_numpy(table.astype(np.float32))
        width = (d + a_eps.shape[-1] + (0 if tab is None else tab.shape[1])
                 + (glimpse.n_features if window else 0))
        layers: list[nn.Module] = []
        for _ in range(4):
            layers += [nn.Linear(width, 64), nn.LeakyReLU()]
            width = 64
        net = nn.Sequential(*layers, nn.Linear(width, d))
        opt = torch.optim.Adam(net.parameters(), 1e-3)

        def predict(part, idx):
            x = [part["z"][idx], part["a"][idx]]
            if tab is not None:
                x.append(tab[part["layout"][idx]])
            if window:
                x.append(part["window"][idx])
            return net(torch.cat(x, 1))
        tr = parts["training layouts"]
        for _ in range(args.iterations):
            idx = torch.randint(0, len(tr["z"]), (64,))
            loss = (predict(tr, idx) - tr["dz"][idx]).pow(2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        cols = []
        with torch.no_grad():
            for label, part in parts.items():
                idx = torch.arange(min(len(part["z"]), 30000))
                err = (predict(part, idx) - part["dz"][idx]).norm(dim=-1) / d_avg
                b = part["blocked"][idx]
                cols.append(f"{label}: free {err[~b].mean():.3f} blocked {err[b].mean():.3f}")
        print(f"  {name:34s} " + "; ".join(cols))

    print("  one-step error / d_avg of an MLP z, a[, context] -> z' - z:")
    fit("no context", None)
    fit("context-AE vector (the bundle's)", ae_vec)
    fit("true obstacle parameters", ctx_params)
    fit("context-AE vector + window at z", ae_vec, window=True)


if __name__ == "__main__":
    main()
