"""Soak check (a script, not collected by pytest): many consecutive ompl.tools.Benchmark runs
of ELAST beside RRT, in rounds, printing the resident memory after each round.

    .venv/bin/python tests/ompl/benchmark_soak.py --runs 1000 --rounds 4

Passes (exit 0) when nothing crashed and the RSS grew by less than --max-growth-mb between
the first and the last round.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000, help="ELAST runs in total")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--n-iter", type=int, default=300)
    ap.add_argument("--max-growth-mb", type=float, default=5.0)
    args = ap.parse_args()

    from ompl import control as oc
    from ompl import tools as ot

    from elast_ompl import ELAST, ElastCfg, build_problem, quiet_ompl
    from elast_ompl.testing import FakeLatentModel

    quiet_ompl("error")
    os.chdir(tempfile.mkdtemp())
    model = FakeLatentModel()
    z_start, z_goal = model.embed(np.array([[-0.6, -0.6], [0.6, -0.6]]))
    cfg = ElastCfg(n_iter=args.n_iter)
    per_round = args.runs // args.rounds
    rss = []
    t0 = time.perf_counter()
    with build_problem(model, z_start, z_goal, cfg) as prob:
        for r in range(args.rounds):
            bm = ot.Benchmark(prob.ss, f"soak{r}")
            bm.addPlanner(ELAST(prob.si, model, cfg, builtin_checker=prob.builtin_checker))
            bm.addPlanner(oc.RRT(prob.si))
            bm.benchmark(ot.Request(0.05, 4096.0, per_round, 0.05, False, False, False))
            exp = bm.getRecordedExperimentData()
            n = [len(p.runs) for p in exp.planners]
            status = [p.runs[-1]["status ENUM"] for p in exp.planners]
            del bm, exp
            rss.append(rss_mb())
            print(f"round {r}: runs {n}, last status {status}, rss {rss[-1]:.1f} MB, "
                  f"{time.perf_counter() - t0:.1f} s", flush=True)
    growth = rss[-1] - rss[0]
    print(f"{args.rounds * per_round} ELAST + {args.rounds * per_round} RRT runs, no crash; "
          f"rss growth first -> last round {growth:+.2f} MB")
    return 0 if growth < args.max_growth_mb else 1


if __name__ == "__main__":
    sys.exit(main())
