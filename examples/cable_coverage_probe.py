"""How well a Cable dataset covers the way between a test case's start and goal: for
validation cases, the retrace controller's path (envs/cable.py, ``CableEnv.rollout``) and,
at each of its states, the mean segment-centre distance to the nearest state of the data
(docs/MODELS.md, "Cable: the data between the configurations").

    MUJOCO_GL=egl python examples/cable_coverage_probe.py --data data/Cable
    MUJOCO_GL=egl python examples/cable_coverage_probe.py --episodes 1000 \\
        --lead-in-max 30 --lead-in-share 0.5     # a fresh in-memory dataset of that policy

    MUJOCO_GL=egl python examples/cable_coverage_probe.py --data data/Cable \\
        --model models/Cable --model-cases 3    # and the model along the same paths

``--data`` reads a collected dataset's states; otherwise ``--episodes`` data episodes are
drawn with ``CableEnv.collect_episode`` under the given data policy (``CableDataPolicyCfg``;
the default's where not given; no file is written). Success needs 1.5 cm; a path state
further than that from every data state lies where the models never saw the cable.
``--model`` also replays the first ``--model-cases`` paths through the gymnasium API and
prints how far each true step moves the model's latent, the ensemble's one-step error on
those steps (both in d_avg) and where ELAST's first query from the start ends at n_iter
5000 and 20000.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob

import numpy as np

import envs
from envs.cable import CableCfg, CableDataPolicyCfg


def data_states(args, env) -> np.ndarray:
    if args.data:
        return np.concatenate([np.load(f)["states"].reshape(-1, len(env.state_names))
                               for f in sorted(glob.glob(f"{args.data}/shard_*.npz"))])
    rng = np.random.default_rng([0, 0, 0])
    return np.concatenate([env.collect_episode(rng, args.horizon)[2]
                           for _ in range(args.episodes)])


def model_along_paths(args, env, u) -> None:
    import elast_ompl
    import training
    from elast_ompl import ElastCfg
    model = training.load_bundle(args.model)
    d_avg = model.calibration.d_avg
    for case in range(args.first_case, args.first_case + args.model_cases):
        task = u.sample_task(np.random.default_rng(case), None)
        ref = u.rollout(task, "retrace")
        obs, _ = env.reset(options={"task": task})
        frames = [obs] + [env.step(a)[0] for a in ref.actions]
        z = model.encode(np.stack(frames))
        step = np.linalg.norm(np.diff(z, axis=0), axis=1) / d_avg
        pred = model.predict(z[:-1], ref.actions.astype(np.float32)).mean(0)
        err = np.linalg.norm(pred - z[1:], axis=1) / d_avg
        zg = model.encode(task.goal_image[None])[0]
        print(f"case {case}: start {np.linalg.norm(zg - z[0]) / d_avg:.1f} d_avg from the "
              f"goal; a true step moves the latent {np.median(step):.2f} d_avg (median), the "
              f"ensemble's one-step error {np.median(err):.2f} (median; max {err.max():.2f})")
        for n_iter in (5000, 20000):
            res = elast_ompl.plan(model, z[0], zg, ElastCfg.for_env("Cable", n_iter=n_iter))
            print(f"  first query, n_iter {n_iter}: {res.n_nodes} nodes, ends "
                  f"{res.goal_distance / d_avg:.2f} d_avg from the goal", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="a collected Cable dataset")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--horizon", type=int, default=25)
    ap.add_argument("--lead-in-max", type=int, default=CableDataPolicyCfg.lead_in_max,
                    help="0: every episode starts at a configuration (the first datasets)")
    ap.add_argument("--lead-in-share", type=float, default=CableDataPolicyCfg.lead_in_share)
    ap.add_argument("--first-case", type=int, default=1000)
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--tol", type=float, default=0.015, help="metres (success: 1.5 cm)")
    ap.add_argument("--model", default=None, help="a Cable bundle to follow the paths with")
    ap.add_argument("--model-cases", type=int, default=3)
    args = ap.parse_args()
    policy = CableDataPolicyCfg(lead_in_max=args.lead_in_max, lead_in_share=args.lead_in_share)
    cfg = dataclasses.replace(CableCfg(), data_policy=policy)
    env = envs.make("Cable", cfg=cfg)
    u = env.unwrapped
    try:
        S = data_states(args, u)
        src = args.data or (f"{args.episodes} episodes, lead_in_max {args.lead_in_max}, "
                            f"share {args.lead_in_share}")
        print(f"data: {len(S)} states ({src})")
        worst, covered, total = [], 0, 0
        for case in range(args.first_case, args.first_case + args.cases):
            task = u.sample_task(np.random.default_rng(case), None)
            path = u.rollout(task, "retrace").states
            d = np.array([np.min(u.state_distances(S, s[None])) for s in path])
            worst.append(d.max())
            covered += int((d <= args.tol).sum())
            total += len(d)
            print(f"case {case} ({task.start_config} -> {task.goal_config}, {len(d) - 1} "
                  f"steps): nearest data state along the path, max {100 * d.max():.1f} cm, "
                  f"median {100 * np.median(d):.1f} cm", flush=True)
        print(f"path states within {100 * args.tol:.1f} cm of a data state: "
              f"{100 * covered / total:.0f} % of {total}; the worst state of a path: median "
              f"{100 * np.median(worst):.1f} cm, {sum(w <= args.tol for w in worst)} of "
              f"{len(worst)} paths covered throughout")
        if args.model:
            model_along_paths(args, env, u)
    finally:
        env.close()


if __name__ == "__main__":
    main()
