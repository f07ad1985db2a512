"""Retrain only a bundle's heads (dynamics ensemble, density, policy) with larger budgets,
keeping its context AE and encoder: does a task's one-step error come from an underfit head
or from the representation?

    python examples/heads_budget.py TASK --data data/TASK --model models/TASK \\
        --out models/TASK_heads [--scale 10] [--heads ensemble,density,policy] [--threads 1]

The new bundle has the quick profile with the iterations of each head in --heads multiplied
by --scale; compare `elast diagnose TASK --model OUT` with the original's (docs/MODELS.md).
"""

from __future__ import annotations

import argparse
import dataclasses

from training import as_training_data, profile, train
from training.config import apply_overrides


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("task")
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", required=True, help="the bundle whose representation is kept")
    ap.add_argument("--out", required=True)
    ap.add_argument("--scale", type=int, default=10)
    ap.add_argument("--heads", default="ensemble,density,policy",
                    help="comma list of the heads whose budget is scaled")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    import envs
    env_id = envs.resolve_env_id(args.task)
    data = as_training_data(envs.load_dataset(args.data, env_id))
    cfg = profile("quick", use_context=data.has_context, env_id=env_id)
    heads = [h for h in args.heads.split(",") if h]
    bad = set(heads) - {"ensemble", "density", "policy"}
    if bad:
        ap.error(f"--heads: unknown {sorted(bad)}; use ensemble, density, policy")
    cfg = apply_overrides(cfg, {k: {"iterations": getattr(cfg, k).iterations * args.scale}
                                for k in heads})
    r = train(data, args.out, cfg, threads=args.threads, reuse_representation=args.model)
    print({k: round(v) for k, v in r.stage_seconds.items()},
          {k: dataclasses.asdict(getattr(cfg, k))["iterations"]
           for k in ("ensemble", "density", "policy")})


if __name__ == "__main__":
    main()
