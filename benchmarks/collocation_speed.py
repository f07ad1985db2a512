"""Seconds per CPC-Collocation query: one fused forward + VJP pass against two calls.

    python benchmarks/collocation_speed.py [--iterations 2000] [--repeats 3]

For the shipped BlockS and BlockParam8 bundles (BlockParam8 with its context glimpse, inside
the execution-feedback wrapper the grid uses there, its memory empty as at a query before any
blocked step; the corrected path is checked in tests/training), plans one query of a test case twice
per repeat: with the model's ``predict_with_vjp`` (one forward pass per Adam iteration, the
default) and through a wrapper that hides it (``predict`` then ``predict_mean_vjp``: two
forward passes, the code before the fused pass). Prints the median seconds of each, their
ratio, and whether the two plans are bit-for-bit the same (they must be). Single-threaded
(as the grid runs). Last line: one JSON object.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import envs  # noqa: E402
from elast_ompl.baselines.collocation import CollocationCfg, collocation_plan  # noqa: E402
from elast_ompl.feedback import FeedbackCfg, FeedbackModel  # noqa: E402
from training import load_bundle  # noqa: E402
from training.paths import MODELS_DIR  # noqa: E402


class _TwoCalls:
    """The model without ``predict_with_vjp``: collocation falls back to two calls."""

    def __init__(self, model):
        self._m = model

    def __getattr__(self, name):
        if name == "predict_with_vjp":
            raise AttributeError(name)
        return getattr(self._m, name)


def _query(name: str):
    model = load_bundle(MODELS_DIR / name)
    env = envs.make(name)
    try:
        task = env.unwrapped.sample_task(np.random.default_rng(0), None)
        bound = model.bind_context(task.context_image)
        start = env.unwrapped.render_state(task.start, task.context)
        z0, zg = bound.encode(np.stack([start, task.goal_image]))
    finally:
        env.close()
    if name == "BlockParam8":  # as the grid plans there: feedback on
        bound = FeedbackModel(bound, FeedbackCfg(), stay_put=True)
    return bound, z0, zg


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cfg = CollocationCfg(iterations=args.iterations)
    out = {"iterations": args.iterations}
    print(f"{'bundle':<14}{'two calls s':>13}{'fused s':>10}{'speed-up':>10}  same plan")
    for name in ("BlockS", "BlockParam8"):
        model, z0, zg = _query(name)
        times: dict[str, list[float]] = {"two": [], "fused": []}
        plans = {}
        for _ in range(args.repeats):
            for key, m in (("two", _TwoCalls(model)), ("fused", model)):
                t0 = time.perf_counter()
                plans[key] = collocation_plan(m, z0, zg, cfg)
                times[key].append(time.perf_counter() - t0)
        two, fused = float(np.median(times["two"])), float(np.median(times["fused"]))
        same = bool(np.array_equal(plans["two"].actions, plans["fused"].actions)
                    and np.array_equal(plans["two"].latents, plans["fused"].latents))
        print(f"{name:<14}{two:>13.3f}{fused:>10.3f}{two / fused:>9.2f}x  {same}")
        out[name] = {"two_calls_s": round(two, 4), "fused_s": round(fused, 4),
                     "speedup": round(two / fused, 3), "same_plan": same}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
