"""A digest of the plans and actions of a few episodes, to check that a refactor leaves
behaviour unchanged bit for bit: run it before and after and compare the printed lines.

    python examples/plan_digest.py                     # BlockS and BlockParam8, shipped models
    python examples/plan_digest.py --cases 5 --planners elast,rrt,cem

Each line is ``env planner case success steps sha256(actions, plans' paths)``; the last
line is the digest of all lines. Episodes are deterministic under their case seeds.
"""
from __future__ import annotations

import argparse
import hashlib

import numpy as np


def episode_digest(ep) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(ep.actions, np.float32).tobytes())
    h.update(np.ascontiguousarray(ep.latents, np.float32).tobytes())
    for plan in ep.plans:
        for name in ("latents", "actions", "edge_kinds"):
            v = getattr(plan, name, None)
            if v is not None:
                h.update(np.ascontiguousarray(np.asarray(v, np.float64)).tobytes())
    return h.hexdigest()[:16]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="BlockS,BlockParam8")
    ap.add_argument("--planners", default="elast,rrt,cem")
    ap.add_argument("--cases", type=int, default=3)
    args = ap.parse_args(argv)
    from elast_cli.main import build_parser
    from elast_cli.planning import replay_cases, single_thread
    single_thread()  # one BLAS/torch thread, as `elast evaluate`; OMPL's console log at warnings
    lines = []
    for env in args.envs.split(","):
        for planner in args.planners.split(","):
            cli = build_parser().parse_args(["evaluate", env, "--planner", planner])
            for i, (_, ep) in enumerate(replay_cases(cli, list(range(args.cases)))):
                line = (f"{env} {planner} {i} {int(ep.success)} {ep.steps} "
                        f"{episode_digest(ep)}")
                print(line, flush=True)
                lines.append(line)
    print("all", hashlib.sha256("\n".join(lines).encode()).hexdigest()[:16])


if __name__ == "__main__":
    main()
