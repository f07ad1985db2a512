"""How far a Cable model's plans reach: along the retrace controller's path of validation
cases (envs/cable.py, ``CableEnv.rollout``), the latent distance to the goal against the
true one, the open-loop drift of the model under the path's own actions, and where ELAST's
query ends when it starts k steps before the goal (docs/MODELS.md, "Cable: how far a plan
reaches").

    MUJOCO_GL=egl python examples/cable_reach_probe.py --model models/Cable --cases 4
    MUJOCO_GL=egl python examples/cable_reach_probe.py --model models/Cable_draw \\
        --env-set draw_radius=0.012 --env-set draw_gradient=true

Per case it prints, at eight points along the path, the true mean segment distance to the
goal (cm), the latent distance of the frame's encoding to the goal's (d_avg) and the open-
loop error of the ensemble's mean rolled out from the start with the path's actions
(d_avg); then, for each k in ``--before``, the latent distance from the path's state k
steps before the goal to the goal, and where the query from there ends (0: within the goal
radius, 1.5 d_avg) for each planner variant (``--variants``: n_iter, or n_iter with the
goal proposal). Cases are drawn with case seeds ``--first-case`` on (validation: 1000 on).
"""

from __future__ import annotations

import argparse

import numpy as np

import elast_ompl
import envs
import training
from elast_cli.common import check_trained_dynamics, make_env
from elast_ompl import ElastCfg

VARIANTS = {"5000": {"n_iter": 5000}, "20000": {"n_iter": 20000}, "50000": {"n_iter": 50000},
            "5000-goalprop": {"n_iter": 5000, "action_sampler": "learned_goal"},
            "20000-discard0.25": {"n_iter": 20000, "r_discard_scale": 0.25}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="models/Cable")
    ap.add_argument("--cases", type=int, default=4)
    ap.add_argument("--first-case", type=int, default=1000)
    ap.add_argument("--before", default="1,2,4,8,16", help="comma list of k")
    ap.add_argument("--variants", default="5000,20000,50000",
                    help=f"comma list of {sorted(VARIANTS)}")
    ap.add_argument("--env-set", action="append", default=None, metavar="FIELD=VALUE")
    args = ap.parse_args()
    model = training.load_bundle(args.model)
    d = model.calibration.d_avg
    env_id = envs.resolve_env_id("Cable")
    env = make_env(env_id, args.env_set)
    u = env.unwrapped
    try:
        check_trained_dynamics(args.model, env, env_id)
        for case in range(args.first_case, args.first_case + args.cases):
            task = u.sample_task(np.random.default_rng(case), None)
            ref = u.rollout(task, "retrace")
            obs, _ = env.reset(options={"task": task})
            frames, states = [obs], [u.state()]
            for a in ref.actions:
                frames.append(env.step(a)[0])
                states.append(u.state())
            z = model.encode(np.stack(frames))
            zg = model.encode(task.goal_image[None])[0]
            true_cm = u.state_distances(np.stack(states), task.goal[None]) * 100
            latent = np.linalg.norm(z - zg, axis=1) / d
            zz, drift = z[:1], [0.0]
            for t, a in enumerate(ref.actions):
                zz = model.predict(zz, a[None].astype(np.float32)).mean(0)
                drift.append(float(np.linalg.norm(zz[0] - z[t + 1]) / d))
            at = np.linspace(0, len(frames) - 1, 8).astype(int)
            n = len(frames) - 1
            print(f"case {case}: retrace path of {n} steps")
            print("  true distance to the goal (cm) ", " ".join(f"{x:5.1f}" for x in true_cm[at]))
            print("  latent distance (d_avg)        ", " ".join(f"{x:5.1f}" for x in latent[at]))
            print("  open-loop drift (d_avg)        ",
                  " ".join(f"{x:5.1f}" for x in np.asarray(drift)[at]))
            for k in (int(x) for x in args.before.split(",")):
                if k > n:
                    continue
                ends = []
                for name in args.variants.split(","):
                    res = elast_ompl.plan(model, z[n - k], zg,
                                          ElastCfg.for_env("Cable", **VARIANTS[name]))
                    ends.append(f"{name}: {res.goal_distance / d:.1f} ({res.n_nodes} nodes)")
                print(f"  k={k:2d}, {latent[n - k]:4.1f} d_avg from the goal; the query ends "
                      + ", ".join(ends), flush=True)
    finally:
        env.close()


if __name__ == "__main__":
    main()
