"""Model quality of the PlaNet and HTM baselines on held-out episodes (docs/BASELINES.md,
"PlaNet, LatCo and HTM"): PlaNet's reconstruction and open-loop prediction error and its
reward head's rank correlation with the true reward; HTM's connectivity AUC on held-out
pairs; pictures of PlaNet's open-loop predictions and of HTM's hallucinations.

    MUJOCO_GL=egl python examples/baseline_quality.py BlockS [--model models/BlockS] \
        [--episodes 100] [--figures docs/img]

The held-out episodes are collected afresh (seed 10000, as `elast diagnose` does), never
the training data. Prediction errors are per-pixel mean squared errors in [0, 1] units,
beside two references: the dataset's mean image, and the last observed frame held.
``action_effect_mse`` is how far the imagined frames move when the actions are set to zero
(the same units): beside ``held_frame_mse`` (how far the true frames move from the last
observed one) it says whether the model's prior uses the actions at all. On the block tasks
``block_px_open_loop`` is how far (in pixels) the imagined block's red centroid is from the
observed one after the imagined steps, beside ``block_px_held`` for the last observed frame.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch


def red_centroid(img: np.ndarray) -> np.ndarray:
    """(64, 64, 3) uint8 -> the (x, y) pixel centroid of its red (the block tasks' block),
    NaN where the image has none."""
    im = img.astype(np.float32)
    w = np.clip(im[..., 0] - 0.5 * (im[..., 1] + im[..., 2]) - 40, 0, None)
    if w.sum() < 1e-3:
        return np.full(2, np.nan)
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    return np.array([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])


def planet_quality(world, ds, distance, context_of, warm: int = 5, horizon: int = 15,
                   n: int = 64, seed: int = 0, block: bool = False) -> tuple[dict, tuple]:
    """PlaNet's figures on ``n`` held-out episodes; ``block``: also where the imagined
    block is (its red centroid) against the observed one after ``horizon`` steps, in px."""
    rng = np.random.default_rng(seed)
    eps = rng.choice(ds.obs.shape[0], min(n, ds.obs.shape[0]), replace=False)
    T1 = ds.obs.shape[1]
    horizon = min(horizon, T1 - warm)
    mean_img = ds.obs.reshape(-1, *ds.obs.shape[2:])[::7].mean(0) / 255.0
    rec, pred, held, mean_ref, r_pred, r_true, effect = [], [], [], [], [], [], []
    block_pred, block_held = [], []
    picture = None
    for k, e in enumerate(eps):
        ctx = context_of(e)
        state, a = world.initial(), None
        for t in range(warm):
            state = world.observe(state, a, ds.obs[e, t], ctx)
            a = ds.actions[e, t]
            feat = torch.cat(state, -1)
            rec.append(((world.decode(feat)[0] / 255.0 - ds.obs[e, t] / 255.0) ** 2).mean())
        g = world.goal(ds.obs[e, -1], ctx)
        st, imgs = state, []
        with torch.no_grad():
            for t in range(warm - 1, warm - 1 + horizon):
                st, _, _ = world.net.prior(st, torch.from_numpy(ds.actions[e, t][None]))
                f = torch.cat(st, -1)
                imgs.append(world.decode(f)[0])
                r_pred.append(float(world.net.reward(f, g)))
                r_true.append(-float(distance(ds.states[e, t + 1][None],
                                              ds.states[e, -1][None])[0]))
            # the same rollout with the actions set to zero: what the actions change
            st0, still = state, []
            for _ in range(horizon):
                st0, _, _ = world.net.prior(st0, torch.zeros(1, ds.actions.shape[-1]))
                still.append(world.decode(torch.cat(st0, -1))[0])
        truth = ds.obs[e, warm: warm + horizon] / 255.0
        imgs = np.stack(imgs) / 255.0
        effect.append(((imgs - np.stack(still) / 255.0) ** 2).mean())
        if block:
            seen = red_centroid(ds.obs[e, warm - 1 + horizon])
            block_pred.append(np.linalg.norm(red_centroid((imgs[-1] * 255).astype(np.uint8))
                                             - seen))
            block_held.append(np.linalg.norm(red_centroid(ds.obs[e, warm - 1]) - seen))
        pred.append(((imgs - truth) ** 2).mean())
        held.append(((ds.obs[e, warm - 1] / 255.0 - truth) ** 2).mean())
        mean_ref.append(((mean_img - truth) ** 2).mean())
        if k == 0:
            picture = (ds.obs[e, warm: warm + horizon], (imgs * 255).round().astype(np.uint8))
    from scipy.stats import spearmanr
    extra = ({"block_px_open_loop": float(np.nanmean(block_pred)),
              "block_px_held": float(np.nanmean(block_held))} if block else {})
    return {"recon_mse": float(np.mean(rec)), "open_loop_mse": float(np.mean(pred)),
            "held_frame_mse": float(np.mean(held)), "mean_image_mse": float(np.mean(mean_ref)),
            "action_effect_mse": float(np.mean(effect)),
            "reward_spearman": float(spearmanr(r_pred, r_true).statistic),
            "warm_frames": warm, "horizon": horizon, "episodes": len(eps), **extra}, picture


def htm_quality(memory, ds, context_of, n: int = 1000, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    N, T1 = ds.obs.shape[:2]
    ep = rng.integers(0, N, n)
    t = rng.integers(0, T1 - 1, n)
    other, t_o = rng.integers(0, N, n), rng.integers(0, T1, n)
    pos, neg = [], []
    for i in range(n):
        c = context_of(ep[i])
        if ds.context_index is not None:  # a negative of the same scene
            same = np.flatnonzero(ds.context_index == ds.context_index[ep[i]])
            other[i] = same[rng.integers(len(same))]
        e = memory.embed(np.stack([ds.obs[ep[i], t[i]], ds.obs[ep[i], t[i] + 1],
                                   ds.obs[other[i], t_o[i]]]), c)
        lg = memory.logits(e[:1], e[1:])[0]
        pos.append(lg[0])
        neg.append(lg[1])
    pos, neg = np.array(pos), np.array(neg)
    from training.htm import pair_auc
    auc = pair_auc(pos, neg)
    return {"connect_auc_heldout": auc, "pairs": n,
            "pos_above_edge": float((pos >= memory.edge_logit).mean()),
            "neg_above_edge": float((neg >= memory.edge_logit).mean())}


def unit_prior_samples(memory, context, n: int, seed: int = 0) -> np.ndarray:
    """What the CVAE decodes from its unit Gaussian prior (HTM's own sampling), beside the
    mixture fitted to its posterior that the planner samples (training.htm.fit_prior)."""
    nets = memory.nets
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        c = nets._cond_images(None if context is None else torch.from_numpy(context)[None], 1)
        u = torch.randn((n, nets.cfg.latent_dim), generator=g)
        x = nets.p(torch.cat([u, nets.cond(c).expand(n, -1)], -1))
        img = (x / nets.norm.scale + nets.norm.mean).clamp(0, 1).mul(255).round()
    return img.permute(0, 2, 3, 1).to(torch.uint8).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("env")
    ap.add_argument("--model", default=None)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--figures", default=None, help="a directory for the pictures")
    args = ap.parse_args()
    torch.set_num_threads(1)
    import envs
    from elast_cli.common import default_model_path, resolve_env
    from elast_cli.main import task_state_distance
    env_id = resolve_env(args.env)
    model = Path(args.model) if args.model else default_model_path(env_id)
    with tempfile.TemporaryDirectory() as tmp:
        envs.collect(env_id, tmp, episodes=args.episodes, seed=10_000, progress=False)
        ds = envs.load_dataset(tmp, env_id)

    def context_of(e):
        return None if ds.context_index is None else ds.context_images[ds.context_index[e]]

    short = envs.short_name(env_id)
    if (model / "baselines" / "planet" / "config.json").exists():
        from training.planet import load_planet
        world = load_planet(model, env_id)
        q, (truth, predicted) = planet_quality(world, ds, task_state_distance(env_id),
                                               context_of, block=short.startswith("Block"))
        print("planet", q)
        if args.figures:
            from elast_cli.figures import save_image_rows
            p = save_image_rows(Path(args.figures) / f"planet_open_loop_{short}.png",
                                [("observed", truth), ("PlaNet, open loop", predicted)],
                                n=len(truth), title=f"{short}: PlaNet's open-loop prediction "
                                f"after {q['warm_frames']} observed frames (held-out episode)")
            print("picture:", p)
    if (model / "baselines" / "htm" / "config.json").exists():
        from training.htm import load_htm
        memory = load_htm(model, env_id)
        print("htm", htm_quality(memory, ds, context_of), "calibrated on the data: AUC",
              round(memory.connect_auc, 3))
        if args.figures:
            from elast_cli.figures import save_image_rows
            imgs = memory.hallucinate(10, context_of(0), seed=0)
            p = save_image_rows(Path(args.figures) / f"htm_samples_{short}.png",
                                [("fitted prior", imgs), ("unit prior", unit_prior_samples(
                                    memory, context_of(0), 10)),
                                 ("held-out data", ds.obs[:10, 0])],
                                title=f"{short}: HTM's CVAE samples")
            print("picture:", p)


if __name__ == "__main__":
    main()
