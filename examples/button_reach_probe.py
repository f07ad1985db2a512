"""Where a Button plan and its execution part: the goal test along the scripted policy's path,
and one ELAST query's path against the frames its own actions produce (docs/MODELS.md,
"Button: where the plans and the hand part").

    MUJOCO_GL=egl python examples/button_reach_probe.py [--model models/Button] [--cases 8]

Part 1, along the scripted policy's path of each case (the policy that defines the test
cases): the latent distance of every frame to the goal image's latent (d_avg) binned by the
true state distance to the goal (hand and button, m), and how many frames of each bin lie
within the goal radius (1.5 d_avg). Part 2, per case: one ELAST query from the start with
Button's defaults, its actions executed open loop in the simulator (as the plan executor
does until the next replan); printed at five points along the executed steps are the
plan's latent distance to the goal, the executed frame's, the gap between the plan's latent
and the frame's, and the frame's true distance to the goal (cm). Cases are drawn with case
seeds ``--first-case`` on (validation: 1000 on).
"""

from __future__ import annotations

import argparse

import numpy as np

import elast_ompl
import envs
import training
from elast_cli.common import check_trained_dynamics, make_env
from elast_ompl import ElastCfg

BINS = ((0.0, 0.02), (0.02, 0.05), (0.05, 0.1), (0.1, 0.2), (0.2, 10.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="models/Button")
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--first-case", type=int, default=1000)
    args = ap.parse_args()
    model = training.load_bundle(args.model)
    d = model.calibration.d_avg
    env_id = envs.resolve_env_id("Button")
    env = make_env(env_id, None)
    u = env.unwrapped
    cfg = ElastCfg.for_env("Button")
    pairs = []  # (latent distance / d_avg, true distance m) along the scripted paths
    try:
        check_trained_dynamics(args.model, env, env_id)
        for case in range(args.first_case, args.first_case + args.cases):
            task = u.sample_task(np.random.default_rng(case), None)
            zg = model.encode(task.goal_image[None])[0]
            obs, info = env.reset(options={"task": task})
            frames, states = [obs], [u.state()]
            while not info["success"] and len(frames) <= envs.STEP_LIMITS["Button"]:
                obs, _, _, _, info = env.step(u.scripted_action())
                frames.append(obs)
                states.append(u.state())
            n_scripted = len(frames) - 1
            z = model.encode(np.stack(frames))
            true = u.state_distances(np.stack(states), task.goal[None])
            pairs += list(zip(np.linalg.norm(z - zg, axis=1) / d, true))
            # part 2: one query from the start, its actions open loop
            obs, _ = env.reset(options={"task": task})
            res = elast_ompl.plan(model, model.encode(obs[None])[0], zg, cfg)
            n = min(len(res.actions), envs.STEP_LIMITS["Button"])
            frames, states = [obs], [u.state()]
            for a in res.actions[:n]:
                frames.append(env.step(a)[0])
                states.append(u.state())
            zr = model.encode(np.stack(frames))
            plan_goal = np.linalg.norm(res.latents[: n + 1] - zg, axis=1) / d
            real_goal = np.linalg.norm(zr - zg, axis=1) / d
            gap = np.linalg.norm(res.latents[: n + 1] - zr, axis=1) / d
            cm = u.state_distances(np.stack(states), task.goal[None]) * 100
            at = np.linspace(0, n, 5).astype(int)
            print(f"case {case}: scripted {n_scripted} steps; query "
                  f"{'exact' if res.exact else 'approximate'}, {len(res.actions)} steps, "
                  f"ends {res.goal_distance / d:.1f} d_avg from the goal")
            for label, row in (("plan's latent to the goal (d_avg) ", plan_goal),
                               ("frame's latent to the goal (d_avg)", real_goal),
                               ("plan against frame (d_avg)        ", gap),
                               ("true distance to the goal (cm)    ", cm)):
                print("  " + label, " ".join(f"{x:5.1f}" for x in row[at]), flush=True)
    finally:
        env.close()
    r = np.asarray(pairs)
    print("scripted paths: latent distance to the goal by true distance")
    for lo, hi in BINS:
        sel = (r[:, 1] >= lo) & (r[:, 1] < hi)
        if sel.any():
            print(f"  {100 * lo:4.0f}-{100 * hi:<4.0f} cm: {sel.sum():4d} frames, latent median "
                  f"{np.median(r[sel, 0]):5.1f} d_avg (min {r[sel, 0].min():4.1f}), "
                  f"{np.count_nonzero(r[sel, 0] <= 1.5)} within the goal radius")


if __name__ == "__main__":
    main()
