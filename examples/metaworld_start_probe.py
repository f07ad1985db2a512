"""How far one step moves a Metaworld model's latent at the test cases' starts, against the
data's mean step (d_avg), and what ELAST's first query does there (docs/MODELS.md, "The
Metaworld and cable tasks").

    MUJOCO_GL=egl python examples/metaworld_start_probe.py [--env Button] [--model DIR] \
        [--data data/Button]

With --data it also prints how far the hand moves a step in the dataset's first shard and
how much of the dataset lies in the start box (``--coverage-only``: that alone).
"""

from __future__ import annotations

import argparse

import numpy as np

import elast_ompl
import envs
import training
from elast_ompl import ElastCfg
from training.paths import MODELS_DIR


def start_box_coverage(data: str, env) -> None:
    """How much of a dataset lies in the test cases' start box of the hand (every plan
    starts there): the share of all states and of the episodes' first states; the share of
    episodes that move each object (by more than 1 cm); Hammer's, those that grasp."""
    import glob
    lo, hi = (np.asarray(b) for b in env.hand_box)
    states = np.concatenate([np.load(f)["states"]
                             for f in sorted(glob.glob(f"{data}/shard_*.npz"))])
    hands = states[..., :3]
    moved = type(env).object_motion(states).moved
    print("data: episodes that move " + ", ".join(f"the {k}: {100 * v:.0f} %"
                                                  for k, v in moved.items()))
    if "hammer" in moved:  # a grasp inside the recorded window: on the table, later lifted
        z = states[..., 6]
        was_down = np.minimum.accumulate(z, axis=1) < 0.035
        grasped = (was_down[:, :-1] & (z[:, 1:] > 0.05)).any(axis=1)
        print(f"data: {100 * grasped.mean():.0f} % of the episodes grasp and lift the hammer "
              "(from the table to 5 cm up) inside the recorded window")
    inside = np.all((hands >= lo) & (hands <= hi), axis=-1)
    print(f"data: {100 * inside.mean():.1f} % of the states and {100 * inside[:, 0].mean():.1f}"
          f" % of the episodes' first states lie in the start box ({len(hands)} episodes)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="Button")
    ap.add_argument("--model", default=None)
    ap.add_argument("--cases", default="1001,1002,1003", help="validation case seeds")
    ap.add_argument("--data", default=None, help="the task's dataset directory")
    ap.add_argument("--coverage-only", action="store_true",
                    help="with --data: only the data's figures, no model")
    args = ap.parse_args()
    env = envs.make(args.env)
    u = env.unwrapped
    if args.data:
        states = np.load(f"{args.data}/shard_00000.npz")["states"]
        hand = 100 * np.linalg.norm(np.diff(states[..., :3], axis=1), axis=-1)
        print(f"data: the hand moves {np.median(hand):.2f} cm a step (median; 90th "
              f"percentile {np.percentile(hand, 90):.2f} cm)")
        start_box_coverage(args.data, u)
    if args.coverage_only:
        env.close()
        return
    model = training.load_bundle(args.model or MODELS_DIR / args.env)
    rng = np.random.default_rng(0)
    print(f"d_avg {model.calibration.d_avg:.3f}")
    try:
        for case in (int(c) for c in args.cases.split(",")):
            task = u.sample_task(np.random.default_rng(case), None)
            obs, _ = env.reset(options={"task": task})
            z = model.encode(obs[None])
            a = rng.uniform(model.action_low, model.action_high, (16, model.action_dim))
            a = a.astype(np.float32)
            pred = np.linalg.norm(model.predict(np.repeat(z, 16, 0), a).mean(0) - z, axis=1)
            true = []
            for ai in a:
                env.reset(options={"task": task})
                o2, *_ = env.step(ai)
                true.append(float(np.linalg.norm(model.encode(o2[None])[0] - z[0])))
            zg = model.encode(task.goal_image[None])[0]
            res = [elast_ompl.plan(model, z[0], zg, ElastCfg.for_env(args.env,
                                                                     r_discard_scale=rd))
                   for rd in (0.5, 0.1)]
            slow = res[1].time_s / max(res[0].time_s, 1e-9)
            print(f"case {case}: one step moves the latent {np.median(true):.3f} (model "
                  f"{np.median(pred):.3f}); first query at r_discard 0.5 / 0.1 d_avg: "
                  f"{res[0].n_nodes} / {res[1].n_nodes} nodes, ends {res[0].goal_distance:.2f}"
                  f" / {res[1].goal_distance:.2f} from the goal "
                  f"({np.linalg.norm(zg - z[0]):.2f} away); the second query took "
                  f"{slow:.0f}x the first")
    finally:
        env.close()


if __name__ == "__main__":
    main()
