"""Plan from images on BlockS with the shipped model: ELAST against OMPL's RRT.

    python examples/plan_blocks.py [--seed 0] [--planner rrt] [--out out/plan_blocks] [--test]

What it does, step by step:

1. loads the shipped BlockS model bundle (``models/BlockS``: CPC encoder, dynamics
   ensemble, NCE density, policy, calibration);
2. samples a *hard* test case (start and goal separated by both walls) and encodes the
   start and goal images into the 16-d latent space;
3. plans one query with ELAST and one with a stock OMPL control planner on the same latent
   problem (same start, goal radius, propagator and transition rejection, same time);
4. executes both in the simulator with the model-predictive loop (encode, plan, act with
   the policy, replan every 50 steps), and
5. writes, per planner, a picture (start, goal, final frame, tree and path in Isomap) and a
   GIF of the executed episode.

It prints something like::

    hard BlockS case 0: start (-0.85, -1.81), goal (-1.79, 1.68)
    first query  elast  : elast: exact, 45 states, cost 59.95, goal distance 0, 704 nodes, ...
    first query  rrt    : rrt: approximate, 41 states, ... goal distance 8.614, ...
    execute      elast  : success in 47 steps (2 plans, 0 approximate, success)
    execute      rrt    : failure in 100 steps (5 plans, 5 approximate, truncated)
    pictures and GIFs in out/plan_blocks/

``--test`` shrinks the budgets (for CI): fewer iterations and steps.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

import envs
from elast_cli.common import default_model_path
from elast_cli.figures import save_episode_gif, save_plan_figure
from elast_ompl import ElastCfg, MPCCfg, plan_with, quiet_ompl, run_episode
from training import load_bundle


def first_query(model, start_image, goal_image, planner: str, cfg: ElastCfg,
                time_limit: float | None):
    """One planning query from the start image to the goal image."""
    z_start, z_goal = model.encode(np.stack([start_image, goal_image]))
    return plan_with(planner, model, z_start, z_goal, cfg, time_limit=time_limit,
                     reseed_ompl=True)


def execute(env, model, task, planner: str, cfg: MPCCfg):
    """Run the MPC loop on the task in the simulator."""
    return run_episode(env, model, task.goal_image, cfg, planner=planner,
                       reset_options={"task": task})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0, help="which hard test case")
    ap.add_argument("--planner", default="rrt", help="stock planner: rrt, est or kpiece1")
    ap.add_argument("--model", default=None, help="bundle (default: the shipped BlockS model)")
    ap.add_argument("--out", default="out/plan_blocks")
    ap.add_argument("--test", action="store_true", help="small budgets, for CI")
    args = ap.parse_args()
    # approximate replans are counted in the summary line below instead of logged per step
    logging.getLogger("elast_ompl").setLevel(logging.ERROR)
    quiet_ompl("warn")  # OMPL's own console log, "debug" until set

    model = load_bundle(args.model or default_model_path("elast/BlockS-v0"), env_id="BlockS")
    cfg = MPCCfg.for_env("BlockS", seed=args.seed)
    if args.test:
        cfg = cfg.replace(n_max=15, planner=cfg.planner.replace(n_iter=1500))
    env = envs.make("BlockS")
    out = Path(args.out)
    try:
        task = env.unwrapped.sample_task(np.random.default_rng(args.seed), "hard")
        start_image = env.unwrapped.render_state(task.start)
        print(f"hard BlockS case {args.seed}: start ({task.start[0]:.2f}, {task.start[1]:.2f}), "
              f"goal ({task.goal[0]:.2f}, {task.goal[1]:.2f})")

        elast = first_query(model, start_image, task.goal_image, "elast", cfg.planner, None)
        print(f"first query  {'elast':<7}: {elast.summary()}")
        # the stock planner gets the time ELAST took (at least 0.1 s)
        budget = max(elast.time_s, 0.1)
        cfg = cfg.replace(time_limit=budget)
        stock = first_query(model, start_image, task.goal_image, args.planner, cfg.planner,
                            budget)
        print(f"first query  {args.planner:<7}: {stock.summary()}")

        for name in ("elast", args.planner):
            ep = execute(env, model, task, name, cfg)
            verdict = "success" if ep.success else "failure"
            print(f"execute      {name:<7}: {verdict} in {ep.steps} steps "
                  f"({len(ep.plans)} plans, {ep.n_approximate} approximate, {ep.end_reason})")
            save_plan_figure(out / f"plan_{name}.png", model, task, ep,
                             title=f"BlockS hard case {args.seed}, {name}")
            save_episode_gif(out / f"episode_{name}.gif", ep.observations, task.goal_image)
    finally:
        env.close()
    print(f"pictures and GIFs in {out}/")


if __name__ == "__main__":
    main()
