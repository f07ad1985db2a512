"""What ELAST's Hammer episodes do with the hand: per validation case, how close the hand
comes to the hammer, how far the hammer is lifted and the nail driven (against the goal's),
and the hand's height range (docs/MODELS.md, "Hammer").

    MUJOCO_GL=egl python examples/hammer_probe.py [--cases 1000,1001,1002,1003] \
        [--samplers uniform,learned_goal] [--model DIR]
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from elast_cli.main import build_parser
from elast_cli.planning import replay_cases, single_thread


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="1000,1001,1002,1003", help="validation case seeds")
    ap.add_argument("--samplers", default="uniform,learned_goal")
    ap.add_argument("--model", default=None)
    args = ap.parse_args()
    logging.getLogger("elast_ompl").setLevel(logging.ERROR)  # one warning per approximate plan
    single_thread()
    cases = [int(c) for c in args.cases.split(",")]
    for sampler in args.samplers.split(","):
        cli = ["evaluate", "Hammer", "--action-sampler", sampler]
        if args.model:
            cli += ["--model", args.model]
        for task, ep in replay_cases(build_parser().parse_args(cli), cases):
            s = np.stack([np.asarray(i["state"]) for i in ep.infos])
            s0, g = np.asarray(task.start), np.asarray(task.goal)
            near = np.linalg.norm(s[:, :3] - s[:, 4:7], axis=1).min()
            print(f"{sampler}: success {ep.success}; hand to hammer at least {near:.3f} m "
                  f"(start {np.linalg.norm(s0[:3] - s0[4:7]):.3f}); hammer lifted "
                  f"{100 * (s[:, 6].max() - s0[6]):.1f} cm (goal {100 * (g[6] - s0[6]):.1f}); "
                  f"nail {s[:, 11].max():.3f} (goal {g[11]:.3f}); hand height "
                  f"{s[:, 2].min():.2f}-{s[:, 2].max():.2f} m (goal {g[2]:.2f})", flush=True)


if __name__ == "__main__":
    main()
