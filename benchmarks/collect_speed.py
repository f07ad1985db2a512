"""How long the default BlockS dataset takes to collect, against per-step and per-render
costs measured in the same run (so the figures compare on a shared machine).

    .venv/bin/python benchmarks/collect_speed.py [--env BlockS|Button|...|all] [--episodes N]
                                                 [--keep DIR] [--workers W]

Prints the env step time, the render times (numpy raster, pybullet tiny renderer; for the
Metaworld and cable tasks the MuJoCo renderer, and the step there includes one render), the
reset time and the collection time of the appendix size (or ``--episodes``); ``--env all``
runs every env of ``DEFAULT_COLLECT`` (Cable and CableParam included). The measured figures,
with the load they were taken under, are in docs/ENVIRONMENTS.md. ``--workers W`` (W > 1)
collects the same dataset again with ``envs.collect(..., workers=W)`` and prints that time as
a ratio to the one-process collection of the same run, and whether the bytes are the same.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import envs


def _median_ms(fn, n: int, repeats: int = 5) -> float:
    """Median over ``repeats`` of the mean time of ``n`` calls, in ms."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t) / n)
    return float(np.median(times)) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="BlockS")
    parser.add_argument("--episodes", type=int, default=None, help="default: appendix size")
    parser.add_argument("--keep", type=Path, default=None, help="collect here and keep it")
    parser.add_argument("--workers", type=int, default=1,
                        help="also collect with this many processes and compare")
    args = parser.parse_args()
    names = list(envs.dataset.DEFAULT_COLLECT) if args.env == "all" else [args.env]
    for name in names:
        print(f"== {envs.resolve_env_id(name)}")
        _bench(name, args.episodes, args.keep / envs.short_name(name) if args.keep and
               len(names) > 1 else args.keep, args.workers)


def _shard_bytes(path: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(path.glob("shard_*.npz"))}


def _bench(name: str, episodes: int | None, keep: Path | None, workers: int = 1) -> None:
    env = envs.make(name)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    actions = rng.uniform(-1, 1, (4000, u.action_space.shape[0])).astype(np.float32)
    it = iter(range(10**9))
    block = hasattr(u, "pybullet_image")

    def step():
        k = next(it) % len(actions)
        if k % 100 == 0 and block:  # a Metaworld reset draws a test case (0.1 s): skip it
            env.reset(seed=k)
        u.step(actions[k])

    step_ms = _median_ms(step, 400 if block else 40)
    if block:
        pos = u.position
        raster_ms = _median_ms(lambda: u.render_state(pos), 2000)
        u.pybullet_image()  # first call adds visual shapes
        tiny_ms = _median_ms(u.pybullet_image, 100)
    else:
        mujoco_ms = _median_ms(u.render_image, 40)
    task = u.sample_task(rng)
    reset_ms = _median_ms(lambda: env.reset(options={"task": task}), 50 if block else 10)
    env.close()

    with tempfile.TemporaryDirectory() as tmp:
        out = keep or Path(tmp) / "data"
        t = time.perf_counter()
        result = envs.collect(name, out, episodes=episodes, overwrite=True, progress=False)
        seconds = time.perf_counter() - t
        if workers > 1:
            t = time.perf_counter()
            envs.collect(name, Path(tmp) / "workers", episodes=episodes, progress=False,
                         workers=workers)
            w_seconds = time.perf_counter() - t
            same = _shard_bytes(out) == _shard_bytes(Path(tmp) / "workers")
    n, T = result.episodes, envs.dataset.DEFAULT_COLLECT[envs.resolve_env_id(name)].horizon
    if block:
        print(f"env step ({u.cfg.substeps} substeps)   {step_ms:8.3f} ms")
        print(f"render numpy raster        {raster_ms:8.4f} ms")
        print(f"render pybullet tiny       {tiny_ms:8.3f} ms")
        print(f"reset to a task (rebuild)  {reset_ms:8.3f} ms")
    else:
        print(f"env step (with render)     {step_ms:8.3f} ms")
        print(f"render mujoco 64x64        {mujoco_ms:8.3f} ms")
        print(f"reset to a task            {reset_ms:8.3f} ms")
    print(f"collect {n} x {T} steps  {seconds:8.1f} s   ({result.bytes_on_disk / 1e6:.1f} MB on "
          f"disk; {seconds / (n * T) * 1e3:.3f} ms per step all in)")
    if workers > 1:
        print(f"collect with {workers} workers  {w_seconds:8.1f} s   ({seconds / w_seconds:.2f}x "
              f"one process's speed in this run; shards {'identical' if same else 'DIFFER'})")
    full = envs.dataset.DEFAULT_COLLECT[envs.resolve_env_id(name)].episodes
    if n != full:  # a short run (--episodes): scaled linearly, fixed costs included
        print(f"extrapolated to {full} x {T}  {seconds / n * full:8.0f} s")


if __name__ == "__main__":
    main()
