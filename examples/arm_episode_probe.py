"""How PlanarArm's ELAST episodes move the arm (docs/MODELS.md, "The encoder's budget"):

    python examples/arm_episode_probe.py --model models/PlanarArm --cases 1000-1011

Per validation case, one MPC episode with the task's defaults (as `elast evaluate`): the
outcome, plans, stalls and steps recorded as blocked, the joint-space distance to the goal
(the larger joint's, rad) at the start, every 5 steps and at the end, how far the arm moved a
step (the larger joint's, rad; at most 0.15) and the applied actions' largest component.
"""

from __future__ import annotations

import argparse

import numpy as np

from elast_cli.common import make_env
from elast_cli.planning import PlanSettings, build_planning, run_case
from elast_ompl.mpc import EXECUTORS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="models/PlanarArm")
    ap.add_argument("--cases", default="1000-1011", help="FIRST-LAST validation case seeds")
    ap.add_argument("--executor", default=None, choices=EXECUTORS,
                    help="the MPC executor (default: the task's)")
    args = ap.parse_args()
    first, _, last = args.cases.partition("-")
    cases = range(int(first), int(last or first) + 1)
    if cases.start < 1000:
        ap.error("--cases: validation cases only (case seeds 1000 and above)")
    run = build_planning(PlanSettings(env="PlanarArm", model=args.model,
                                     executor=args.executor))
    env = make_env(run.env_id)
    speeds, actions, done = [], [], 0
    try:
        for case in cases:
            task, ep, _ = run_case(env, run.model, run.planner, run.cfg, case, None,
                                   run.controller)
            q = np.vstack([np.asarray(task.start)[:2]]
                          + [np.asarray(i["state"])[:2] for i in ep.infos])
            dist = np.abs(q - np.asarray(task.goal)[:2]).max(1)
            step = np.abs(np.diff(q, axis=0)).max(1)
            big = np.abs(ep.actions).max(1)
            speeds.append(step.mean())
            actions.append(big.mean())
            done += ep.success
            print(f"case {case}: {ep.end_reason} after {ep.steps} steps, {len(ep.plans)} plans, "
                  f"{ep.n_stalls} stalls, {ep.n_blocked} blocked; to the goal "
                  f"{dist[0]:.2f} -> {dist[-1]:.2f} rad (every 5 steps: "
                  f"{' '.join(f'{d:.1f}' for d in dist[::5])}); {step.mean():.3f} rad a step, "
                  f"largest action component {big.mean():.2f}", flush=True)
    finally:
        env.close()
    print(f"{done} of {len(cases)} solved; the arm moved {min(speeds):.3f}-{max(speeds):.3f} rad "
          f"a step (mean {np.mean(speeds):.3f}), the largest action component "
          f"{np.mean(actions):.2f} on average")


if __name__ == "__main__":
    main()
