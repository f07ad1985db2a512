"""Time to train every BlockS model with the ``quick`` profile, and what ``paper`` would take.

    python benchmarks/train_speed.py [--data data/BlockS] [--threads 2]

Collects the default BlockS dataset if it is missing, trains the quick profile into a
temporary directory, and prints the seconds per model (stage), seconds per iteration,
and the projected time of the paper profile (appendix A.1.3 iteration counts x the
measured seconds per iteration). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import envs
from training import as_training_data, profile, train
from training.paths import DATA_DIR


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(DATA_DIR / "BlockS"))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    if not (Path(args.data) / "meta.json").exists():
        envs.collect("BlockS", args.data, progress=False)
    data = as_training_data(envs.load_dataset(args.data, "BlockS"))
    quick, paper = profile("quick"), profile("paper")
    iters = {"encoder": (quick.encoder.iterations, paper.encoder.iterations),
             "ensemble": (quick.ensemble.iterations, paper.ensemble.iterations),
             "density": (quick.density.iterations, paper.density.iterations),
             "policy": (quick.policy.iterations, paper.policy.iterations)}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        r = train(data, Path(tmp) / "m", quick, progress=False, threads=args.threads)
        total = time.perf_counter() - t0
    out = {"quick_total_s": round(total, 1), "threads": args.threads}
    paper_total = r.stage_seconds.get("encode_dataset", 0.0)
    print(f"{'stage':<16}{'quick s':>10}{'s/iter':>10}{'paper iters':>13}{'paper s':>10}")
    for stage, sec in r.stage_seconds.items():
        if stage == "total":
            continue
        q, p = iters.get(stage, (None, None))
        per = sec / q if q else None
        proj = per * p if per else sec
        paper_total += proj if q else 0.0
        out[f"{stage}_s"] = round(sec, 2)
        print(f"{stage:<16}{sec:>10.1f}{(per or 0):>10.4f}{(p or 0):>13}{proj:>10.0f}")
    out["paper_projected_s"] = round(paper_total, 0)
    print(f"quick total {total:.0f} s; paper profile projected {paper_total / 3600:.1f} h "
          f"on this machine")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
