"""Composite pictures of each environment for the docs: a hard test case (start and goal
images, the context image where there is one), the geodesic controller's path, and frames of
a random-policy trajectory as the dataset records them.

    python -m envs.figures docs/img        # writes docs/img/env_<name>.png (blocks, arms)
    python -m envs.figures docs/img --metaworld   # Button, Drawer, Hammer: start, goal, data
    python -m envs.figures docs/img --cable       # Cable, CableParam: case, solution, data
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import numpy as np

from envs import ARM_IDS, CABLE_IDS, ENV_IDS, METAWORLD_IDS, make, resolve_env_id
from envs.controllers import rollout
from envs.dataset import DEFAULT_COLLECT, CollectCfg, collect_shard

logger = logging.getLogger(__name__)


def env_figure(name: str, out: Path, seed: int = 0) -> Path:
    """Write ``out/env_<name>.png`` and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.patches import Rectangle
    from tqdm.auto import tqdm

    env = make(name)
    base = env.unwrapped
    try:
        rng = np.random.default_rng(seed)
        task = base.sample_task(rng)
        path = rollout(env, task, "geodesic")
        frames = collect_shard(base, np.random.default_rng([seed, 2]), range(1),
                                CollectCfg(episodes=1, per_context=1), None if task.context
                                is None else task.context[None], tqdm(disable=True))["obs"][0]
        panels = [("start", base.render_state(task.start, task.context)),
                  ("goal", task.goal_image)]
        if task.context_image is not None:
            panels.append(("context", task.context_image))
        panels.append(("geodesic path", base.context_image(task.context)))
        panels += [(f"data t={t}", frames[t]) for t in (0, 8, 16, 25)]
        # the arms: the image shows the workspace, states are joint angles (drawn at the tip)
        H = getattr(base.cfg, "workspace_half", base.cfg.half_size)
        to_xy = getattr(base, "tip_positions", lambda q: np.asarray(q).reshape(-1, 2))
        fig, axes = _image_row(panels, (-H, H, -H, H), fontsize=7)
        ax = axes["geodesic path"]
        xy = to_xy(path.states[:, :2])
        ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:red", lw=1)
        ax.plot(*to_xy(task.start)[0], "o", color="tab:red", ms=3)
        ax.plot(*to_xy(task.goal)[0], "*", color="tab:green", ms=6)
        if base.one_way is not None:
            x0, x1, y0, y1 = base.one_way.box
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--",
                                   ec="tab:blue", lw=0.8))
            ax.annotate("", (x0 + 0.5 * (x1 - x0), y0), (x0 + 0.5 * (x1 - x0), y1),
                        arrowprops={"arrowstyle": "->", "color": "tab:blue"})
        ax.set_xlabel(f"{path.steps} steps, {'ok' if path.success else 'failed'}",
                      fontsize=6, labelpad=1)
        fig.suptitle(f"{resolve_env_id(name)} ({task.difficulty} test case)", fontsize=8, y=0.98)
        return _save(fig, out, name)
    finally:
        env.close()


def _image_row(panels: list[tuple[str, np.ndarray]], extent: tuple | None = None,
               fontsize: int = 6) -> tuple[Any, dict[str, Any]]:
    """One figure row of (title, image) panels without ticks: (figure, {title: axes})."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(1.45 * len(panels), 1.95), dpi=100)
    for ax, (title, img) in zip(axes, panels):
        ax.imshow(img, extent=extent, interpolation="nearest")
        ax.set_title(title, fontsize=fontsize)
        ax.set_xticks([])
        ax.set_yticks([])
    return fig, dict(zip([t for t, _ in panels], axes))


def _save(fig: Any, out: Path, name: str) -> Path:
    """Lay out ``fig`` under its suptitle, write it to ``out/env_<name>.png`` and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout(pad=0.3, rect=(0, 0, 1, 0.92))
    out.mkdir(parents=True, exist_ok=True)
    dest = out / f"env_{name}.png"
    fig.savefig(dest)
    plt.close(fig)
    return dest


def metaworld_figure(name: str, out: Path, seed: int = 0) -> Path:
    """Write ``out/env_<name>.png`` for a Metaworld task: a test case's start and goal images
    and frames of a data episode (the first of a few in which an object moves)."""
    import matplotlib

    matplotlib.use("Agg")

    env = make(name)
    base = env.unwrapped
    try:
        task = base.sample_task(np.random.default_rng(seed))
        start, _ = env.reset(options={"task": task})
        rng = np.random.default_rng([seed, 2])
        for _ in range(8):
            frames, _, states = base.collect_episode(rng, 50)
            if min(base.object_motion(states[None]).moved.values()) > 0:
                break
        panels = [("start", start), (f"goal ({task.scripted_steps} scripted steps)",
                                     task.goal_image)]
        panels += [(f"data t={t}", frames[t]) for t in (0, 10, 20, 30, 40, 50)]
        fig, _ = _image_row(panels)
        fig.suptitle(f"{resolve_env_id(name)}: a test case and a data episode (64x64)",
                     fontsize=8, y=0.98)
        return _save(fig, out, name)
    finally:
        env.close()


def cable_figure(name: str, out: Path, seed: int = 0) -> Path:
    """Write ``out/env_<name>.png`` for a cable task: a test case's start and goal (and
    context) images, the retrace controller's path of the driven end, and frames of a data
    episode in the same layout."""
    import matplotlib

    matplotlib.use("Agg")

    env = make(name)
    base = env.unwrapped
    try:
        task = base.sample_task(np.random.default_rng(seed))
        ref = base.rollout(task, "retrace")
        start, _ = env.reset(options={"task": task})
        T = DEFAULT_COLLECT[resolve_env_id(name)].horizon
        frames, _, _ = base.collect_episode(np.random.default_rng([seed, 2]), T, task.context)
        panels = [(f"start ({task.start_config})", start),
                  (f"goal ({task.goal_config})", task.goal_image)]
        if task.context_image is not None:
            panels.append(("context", task.context_image))
        panels.append(("retrace path", start))
        panels += [(f"data t={t}", frames[t]) for t in np.linspace(0, T, 4).round().astype(int)]
        H = base.cfg.half_size
        fig, axes = _image_row(panels, (-H, H, -H, H))
        ax = axes["retrace path"]
        ax.plot(ref.ends[:, 0], ref.ends[:, 1], "-", color="tab:blue", lw=0.8)
        ax.plot(*task.goal_nodes[-1], "*", color="tab:green", ms=6)
        ax.set_xlabel(f"{ref.steps} steps, {'ok' if ref.success else 'failed'}",
                      fontsize=6, labelpad=1)
        fig.suptitle(f"{resolve_env_id(name)}: a test case, its reference solution, a data "
                     f"episode (64x64)", fontsize=8, y=0.98)
        return _save(fig, out, name)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m envs.figures")
    parser.add_argument("out", nargs="?", default="docs/img")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--metaworld", action="store_true",
                        help="only the Metaworld tasks (needs metaworld and mujoco)")
    parser.add_argument("--cable", action="store_true",
                        help="only the cable tasks (needs mujoco)")
    args = parser.parse_args(argv)
    if args.cable:
        for name in CABLE_IDS:
            print(cable_figure(name, Path(args.out), args.seed))
        return 0
    if args.metaworld:
        for name in METAWORLD_IDS:
            print(metaworld_figure(name, Path(args.out), args.seed))
        return 0
    for name in {**ENV_IDS, **ARM_IDS}:
        print(env_figure(name, Path(args.out), args.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
