"""What rewiring (appendix D.4) does to ELAST's plans in latent space, query by query.

    .venv/bin/python examples/rewire_path_cost.py [--env BlockS --difficulty hard] [--queries 20]

Plans the first query of test cases 0..N-1 (start image -> goal image, the environment's
Table 3 budget, planner seed 0) twice with the same bundle: with rewiring (the default) and
without (the ``no_rewire`` ablation). Prints, for each, how many plans are exact, the mean
latent path length (``PlanResult.cost``, the sum of latent edge lengths) and the mean
number of waypoints, and over the queries both plans solve the mean ratio of the path
lengths (no rewiring / rewiring). docs/BASELINES.md (D.4) compares it with the executed
step counts of `elast evaluate ... --ablation no_rewire`.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402

import numpy as np  # noqa: E402

import envs  # noqa: E402
from elast_ompl.planner.cfg import ElastCfg  # noqa: E402
from elast_ompl.planner.search import plan  # noqa: E402
from training import load_bundle  # noqa: E402
from training.paths import MODELS_DIR  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="BlockS")
    ap.add_argument("--difficulty", default="hard", help="'none' for the env's default")
    ap.add_argument("--model", default=None, help="bundle (default: models/<env>)")
    ap.add_argument("--queries", type=int, default=20)
    args = ap.parse_args()
    diff = None if args.difficulty in ("none", "") else args.difficulty
    model = load_bundle(args.model or MODELS_DIR / args.env)
    env = envs.make(args.env)
    u = env.unwrapped
    rows: dict[bool, list[tuple[bool, float, int]]] = {True: [], False: []}
    try:
        for i in range(args.queries):
            task = u.sample_task(np.random.default_rng(i), diff)
            bound = model.bind_context(task.context_image)
            start = u.render_state(task.start, task.context)
            z0, zg = bound.encode(np.stack([start, task.goal_image]))
            for rewire in (True, False):
                cfg = ElastCfg.for_env(args.env, seed=0).replace(rewire=rewire)
                r = plan(bound, z0, zg, cfg)
                rows[rewire].append((bool(r.exact), float(r.cost), len(r.latents)))
    finally:
        env.close()
    out = {"env": args.env, "difficulty": diff, "queries": args.queries}
    for rewire, label in ((True, "rewiring"), (False, "no rewiring")):
        a = np.array(rows[rewire], float)
        out[label] = {"exact": int(a[:, 0].sum()), "latent_cost_mean": round(a[:, 1].mean(), 2),
                      "waypoints_mean": round(a[:, 2].mean(), 1)}
        print(f"{label:<12} exact {int(a[:, 0].sum())}/{args.queries}  latent path length "
              f"{a[:, 1].mean():.1f}  waypoints {a[:, 2].mean():.1f}")
    both = [(x[1], y[1]) for x, y in zip(rows[True], rows[False]) if x[0] and y[0]]
    if both:
        ratio = float(np.mean([b / a for a, b in both]))
        out["paired_cost_ratio"] = round(ratio, 3)
        out["paired_queries"] = len(both)
        print(f"no rewiring / rewiring, path length over the {len(both)} queries both solve: "
              f"{ratio:.2f}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
