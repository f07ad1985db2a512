"""How far one PlanarArm query reaches, and why its goal edge fails (docs/MODELS.md,
"PlanarArm: how far one query reaches"):

    MUJOCO_GL=egl python examples/arm_reach_probe.py --model models/PlanarArm \\
        --cases 1000 1005 1007 1009 1015 --n-iter 5000 20000 --data data/PlanarArm

Per validation case and budget: the latent distance from start to goal, where ELAST's
first query ends (its distance to z_goal), the tree's size and how many candidate
expansions were discarded (within r_discard of a node) or rejected (density, variance).
Then, for the first case and budget, why no edge reaches z_goal: the density and the policy's replay
error of the edges from the tree's nodes nearest the goal, against those from encoded
images of configurations within one step of the goal. With ``--data``, the ensemble's
open-loop error along recorded trajectories (the last shard's), in d_avg, by step.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from elast_cli.common import make_env
from elast_cli.planning import PlanSettings, build_planning
from elast_ompl.planner.search import ElastSearch
from elast_ompl.planner.transitions import TransitionChecker


def edge_figures(ch: TransitionChecker, z_from: np.ndarray, z_goal: np.ndarray):
    """Log density of each edge z_from -> z_goal and the policy's replay error, in d_avg."""
    to = np.broadcast_to(z_goal, z_from.shape)
    mean, _ = ch.predict(z_from, ch.propose_action(z_from, to))
    return ch.log_density(z_from, to), np.linalg.norm(mean - z_goal, axis=1) / ch.cal.d_avg


def open_loop_error(run, data_dir: str, horizon: int = 20) -> np.ndarray:
    """Mean open-loop error (d_avg) of the ensemble mean rolled out from each recorded
    trajectory's first latent under its own actions, at steps 1..horizon."""
    meta = json.loads((Path(data_dir) / "meta.json").read_text())
    shard = np.load(Path(data_dir) / f"shard_{meta['n_shards'] - 1:05d}.npz")
    ctx = np.load(Path(data_dir) / "contexts.npz")["context_images"]
    errs = []
    for ep in range(0, len(shard["actions"]), 4):
        bound = run.model.bind_context(ctx[int(shard["context_index"][ep])])
        ch = TransitionChecker(bound, run.cfg.planner)
        z = bound.encode(shard["obs"][ep])
        zh, e = z[:1], []
        for t in range(horizon):
            zh, _ = ch.predict(zh, shard["actions"][ep][t:t + 1])
            e.append(float(np.linalg.norm(zh[0] - z[t + 1])) / ch.cal.d_avg)
        errs.append(e)
    return np.mean(errs, 0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="models/PlanarArm")
    ap.add_argument("--cases", type=int, nargs="+", default=[1000, 1005, 1007, 1009, 1015])
    ap.add_argument("--n-iter", type=int, nargs="+", default=[5000, 20000])
    ap.add_argument("--data", default=None, help="a PlanarArm dataset for the open-loop error")
    args = ap.parse_args()
    if min(args.cases) < 1000:
        ap.error("--cases: validation cases only (case seeds 1000 and above)")
    run = build_planning(PlanSettings(env="PlanarArm", model=args.model))
    env = make_env(run.env_id)
    try:
        u = env.unwrapped
        for k, case in enumerate(args.cases):
            task = u.sample_task(np.random.default_rng(case), None)
            bound = run.model.bind_context(task.context_image)
            zs, zg = bound.encode(np.stack([u.render_state(task.start, task.context),
                                            task.goal_image]))
            first = None
            for n in args.n_iter:
                search = ElastSearch(bound, zs, zg, run.cfg.planner.replace(seed=case, n_iter=n))
                r = search.run(None)
                d_avg = search.checker.cal.d_avg
                print(f"case {case} n_iter {n}: start-goal {np.linalg.norm(zs - zg) / d_avg:.1f} "
                      f"d_avg, query ends {r.goal_distance / d_avg:.2f} d_avg from z_goal "
                      f"({r.status.name.lower()}); {r.n_nodes} nodes, {r.n_discarded} discarded, "
                      f"{r.n_rejected_density} density / {r.n_rejected_variance} variance "
                      "rejections")
                first = first or search
            if k:
                continue
            search = first  # why the first budget's goal edges fail
            ch = search.checker
            tree = search.tree.states[:search.tree.n]
            near = np.argsort(np.linalg.norm(tree - zg, axis=1))[:8]
            ld, rep = edge_figures(ch, tree[near], zg)
            print(f"  density threshold (tau_t) {ch.density_thr:.2f}; edges to z_goal from the "
                  f"8 nearest nodes: log density {np.round(ld, 1)}, replay error "
                  f"{np.round(rep, 2)} d_avg")
            rng = np.random.default_rng(0)
            goal = np.asarray(task.goal, np.float64)
            imgs = []
            for _ in range(8):
                st = np.asarray(task.start, np.float64).copy()
                st[:2] = goal[:2] + rng.uniform(-0.12, 0.12, 2)
                imgs.append(u.render_state(st, task.context))
            zn = bound.encode(np.stack(imgs))
            ld, rep = edge_figures(ch, zn, zg)
            gap = np.linalg.norm(tree[None] - zn[:, None], axis=2).min(1) / ch.cal.d_avg
            print(f"  from 8 encoded configurations within 0.12 rad of the goal: log density "
                  f"{np.round(ld, 1)}, replay error {np.round(rep, 2)} d_avg; the tree's "
                  f"nearest node lies {np.round(gap, 2)} d_avg from each")
    finally:
        env.close()
    if args.data:
        print("open-loop error (d_avg) at steps 1..20:",
              np.round(open_loop_error(run, args.data), 2))


if __name__ == "__main__":
    main()
