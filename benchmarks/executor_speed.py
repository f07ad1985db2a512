"""What an MPC step's action costs under each executor, against one planning query.

    python benchmarks/executor_speed.py [--env PlanarArm] [--case 1000] [--repeats 5]

One thread (OMP/OPENBLAS/MKL_NUM_THREADS=1 before numpy and torch are imported). One
episode of validation case ``--case`` (a case seed of 1000 and above) runs with the task's
defaults and the shipped seed-0 model, bound to the case's context image; its first plan is
the path every executor is timed on. For each waypoint i of that path the executors choose
the action from latent i: the policy executor (``_choose_target``: the policy's actions
towards the next ``shortcut`` waypoints and the edge test) and the progress executor
(``_progress_action``: ``progress_candidates`` sampled actions propagated and tested). The
two are interleaved, ``--repeats`` times over the whole path, so both see the same machine
load; the figures are medians per step. Printed: each executor's time a step, the progress
executor's as a ratio to the policy executor's, and both as a fraction of the episode's
median planning query. Timings on a shared machine are noisy: compare the ratios.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="PlanarArm")
    ap.add_argument("--case", type=int, default=1000, help="a validation case seed (>= 1000)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    if args.case < 1000:
        ap.error("--case: validation cases only (case seeds 1000 and above)")
    import torch

    from elast_cli.common import make_env
    from elast_cli.planning import PlanSettings, build_planning, run_case
    from elast_ompl.mpc import _choose_target, _progress_action
    from elast_ompl.planner.transitions import TransitionChecker
    torch.set_num_threads(1)

    run = build_planning(PlanSettings(env=args.env))
    env = make_env(run.env_id)
    try:
        task, ep, _ = run_case(env, run.model, run.planner, run.cfg, args.case, None,
                               run.controller)
    finally:
        env.close()
    if not ep.plans or len(ep.plans[0].latents) < 3:
        raise SystemExit(f"case {args.case}: the first plan has fewer than 3 waypoints; "
                         "pick another --case")
    model = run.model.bind_context(task.context_image)
    cfg = run.cfg.replace(executor="progress")
    checker = TransitionChecker(model, cfg.planner)
    path = np.asarray(ep.plans[0].latents, np.float32)
    rng = np.random.default_rng(0)
    times = {"policy": [], "progress": []}
    for _ in range(args.repeats):
        for i in range(len(path) - 1):
            t = time.perf_counter()
            _choose_target(model, checker, path[i], path, i, cfg.shortcut)
            times["policy"].append(time.perf_counter() - t)
            t = time.perf_counter()
            _progress_action(checker, path[i], path, i, cfg, rng)
            times["progress"].append(time.perf_counter() - t)
    query = float(np.median(ep.planning_times))
    pol, prog = (float(np.median(times[k])) for k in ("policy", "progress"))
    print(f"{args.env} case {args.case}: first plan {len(path)} waypoints, "
          f"{len(times['policy'])} steps timed per executor")
    print(f"policy executor   {pol * 1e3:7.2f} ms a step  ({pol / query:.4f} of a query)")
    print(f"progress executor {prog * 1e3:7.2f} ms a step  ({prog / query:.4f} of a query; "
          f"{cfg.progress_candidates} draws, window {cfg.progress_window})")
    print(f"progress / policy {prog / pol:.1f}x; median planning query {query * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
