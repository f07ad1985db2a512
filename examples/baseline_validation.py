"""The validation-case checks behind the new baselines' defaults (docs/BASELINES.md, "PlaNet,
LatCo and HTM"); validation cases only (case seeds 1000 and above):

    python examples/baseline_validation.py latco-dyn-weight   # LatCo's final dynamics weight
    python examples/baseline_validation.py htm-edge-quantile  # HTM's edge threshold (refits!)
    python examples/baseline_validation.py htm-samples --samples 1000 --cases 5

``htm-edge-quantile`` refits the HTM beside models/BlockS for each quantile and leaves it
refitted at the last one (the default, 0.5); each writes results/validation/*.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from elast_cli.planning import PlanSettings, build_planning, run_case, single_thread


def success(planner: str, difficulty: str, cases: int, **cfg_changes) -> list[bool]:
    """Episodes of ``planner`` on BlockS validation cases 1000.., its controller's config
    changed by ``cfg_changes``."""
    import envs
    run = build_planning(PlanSettings("BlockS", difficulty=difficulty, planner=planner))
    ctl = run.controller
    ctl.cfg = dataclasses.replace(ctl.cfg, **cfg_changes)
    env = envs.make(run.env_id)
    try:
        out = []
        for i in range(cases):
            _, ep, _ = run_case(env, run.model, planner, run.cfg, 1000 + i, difficulty, ctl)
            out.append(bool(ep.success))
            print(planner, cfg_changes, i, ep.success, flush=True)
        return out
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("check", choices=["latco-dyn-weight", "htm-edge-quantile", "htm-samples"])
    ap.add_argument("--cases", type=int, default=10)
    ap.add_argument("--samples", type=int, default=1000)
    args = ap.parse_args()
    single_thread()
    if args.check == "latco-dyn-weight":
        res = {str(w): success("latco", "easy", args.cases, dyn_weight_final=w)
               for w in (100.0, 1000.0, 10000.0)}
        path = "results/validation/BlockS_easy_latco_dyn_weight.json"
        json.dump({"what": "LatCo dyn_weight_final on BlockS easy validation cases, seed 0",
                   "success": res}, open(path, "w"), indent=1)
    elif args.check == "htm-samples":
        ok = success("htm", "medium", args.cases, n_samples=args.samples)
        print(f"n_samples {args.samples}: {sum(ok)} of {len(ok)}")
    else:
        import envs
        from training.data import as_training_data
        from training.htm import refit_memory
        data = as_training_data(envs.load_dataset("data/BlockS", "elast/BlockS-v0"))
        for q in (0.1, 0.9, 0.5):
            print(refit_memory(data, "models/BlockS", edge_quantile=q))
            ok = success("htm", "medium", args.cases)
            path = f"results/validation/BlockS_medium_htm_q{q}.json"
            json.dump({"edge_quantile": q, "success": ok}, open(path, "w"), indent=1)
            print(f"edge_quantile {q}: {sum(ok)} of {len(ok)}")


if __name__ == "__main__":
    main()
