"""Train a task's model with changed training settings, to measure a per-task override
before it goes into ``training.config.QUICK_OVERRIDES`` (docs/MODELS.md):

    python examples/train_variant.py Cable --data data/Cable --out models/Cable_k3 \\
        --set encoder.k=3 [--set encoder.iterations=3000] [--profile quick] [--threads 1]
    python examples/train_variant.py Cable --data data/Cable --out models/Cable_roll5 \\
        --set ensemble.rollout_steps=5 --reuse-representation models/Cable   # heads only

Each --set is SUBCONFIG.FIELD=VALUE (a number, true/false, or text) applied over the
profile with the environment's own overrides; the bundle records the whole config.
Resumable like `elast train` (rerun the same command).
"""

from __future__ import annotations

import argparse
import json

import envs
from training import as_training_data, profile, train
from training.config import apply_overrides


def parse_set(text: str) -> tuple[str, str, object]:
    key, _, raw = text.partition("=")
    sub, _, field = key.partition(".")
    if not raw or not field:
        raise argparse.ArgumentTypeError(f"--set takes SUBCONFIG.FIELD=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except ValueError:
        value = raw
    return sub, field, value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("task")
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--set", dest="sets", type=parse_set, action="append", default=[])
    ap.add_argument("--profile", default="quick", choices=["quick", "paper"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reuse-representation", metavar="BUNDLE",
                    help="keep BUNDLE's encoder (same dataset and encoder settings) and train "
                         "the heads only")
    args = ap.parse_args()
    env_id = envs.resolve_env_id(args.task)
    data = as_training_data(envs.load_dataset(args.data, env_id))
    cfg = profile(args.profile, seed=args.seed, use_context=data.has_context, env_id=env_id)
    over: dict = {}
    for sub, field, value in args.sets:
        over.setdefault(sub, {})[field] = value
    cfg = apply_overrides(cfg, over)
    r = train(data, args.out, cfg, threads=args.threads,
              reuse_representation=args.reuse_representation)
    print(json.dumps({"out": args.out, "overrides": over,
                      "stage_seconds": {k: round(v) for k, v in r.stage_seconds.items()}}))


if __name__ == "__main__":
    main()
