"""How much of a cable step a single frame cannot predict (docs/ENVIRONMENTS.md, "The
cable's hidden motion"):

    MUJOCO_GL=egl python examples/cable_markov_probe.py [--env Cable] [--episodes 20] \\
        [--env-set quasi_static=false]

An image shows the cable's shape, not how its segments are moving. Along random-action
episodes (uniform actions, from the environment's own test-case starts), each step is
simulated twice from the same shape and action: once with the velocities the previous
steps left, once with every velocity set to zero. The mean distance between the two
outcomes' segment centres is motion that the shape and the action alone do not determine,
printed against the step's own mean segment motion.

With ``--cases N`` it also runs the retrace controller on the validation cases 1000..1000+N-1
(how many steps the reference needs, against the 50-step limit) and ``physics_check`` (how
far the cable and the end reach into the posts): what a setting costs the task.
"""

from __future__ import annotations

import argparse

import numpy as np

from elast_cli.common import make_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="Cable", choices=["Cable", "CableParam"])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--cases", type=int, default=0,
                    help="validation cases for the retrace controller's steps (0: none)")
    ap.add_argument("--env-set", dest="env_set", action="append", default=[],
                    metavar="FIELD=VALUE")
    args = ap.parse_args()
    env = make_env(f"elast/{args.env}-v0", args.env_set)
    try:
        u = env.unwrapped
        rng = np.random.default_rng(0)
        hidden, motion, end = [], [], []
        for ep in range(args.episodes):
            env.reset(seed=ep)
            for t in range(args.steps):
                a = rng.uniform(-1, 1, 2).astype(np.float32)
                if t >= 3:  # after a few steps, the cable is moving
                    p0 = u.segment_centres()
                    p1, p2 = u.step_outcomes(a)
                    hidden.append(np.linalg.norm(p1 - p2, axis=1).mean())
                    motion.append(np.linalg.norm(p1 - p0, axis=1).mean())
                    end.append(np.linalg.norm(p1[-1] - p2[-1]))
                env.step(a)
        steps = []
        for case in range(1000, 1000 + args.cases):
            r = u.rollout(u.sample_task(np.random.default_rng(case)), "retrace")
            steps.append(len(r.actions) if r.success else -1)
        physics = u.physics_check(steps=1500, seed=3) if args.cases else None
    finally:
        env.close()
    hidden, motion, end = (1000 * np.asarray(x) for x in (hidden, motion, end))
    print(f"{args.env} {' '.join(args.env_set) or '(defaults)'}: {len(hidden)} steps; mean "
          f"segment motion a step {motion.mean():.1f} mm; with the velocities zeroed the "
          f"segments end {hidden.mean():.1f} mm away (median {np.median(hidden):.1f}, 90th "
          f"percentile {np.percentile(hidden, 90):.1f}), the segment at the driven end "
          f"{end.mean():.1f} mm")
    if steps:
        ok = [k for k in steps if k >= 0]
        print(f"retrace controller, cases 1000-{999 + len(steps)}: {len(ok)} of {len(steps)} "
              f"solved, steps median {np.median(ok):.1f}, max {max(ok)} (limit {u.max_steps})")
        print(f"physics_check (1500 steps): cable {1000 * physics.penetration:.2f} mm and end "
              f"{1000 * physics.end_penetration:.2f} mm into a post at most")


if __name__ == "__main__":
    main()
