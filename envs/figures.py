"""Composite pictures of each environment for the docs: a hard test case (start and goal
images, the context image where there is one), the geodesic controller's path, and frames of
a random-policy trajectory as the dataset records them.

    python -m envs.figures docs/img        # writes docs/img/env_<name>.png
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from envs import ENV_IDS, make
from envs.controllers import rollout
from envs.dataset import CollectCfg, _collect_shard

logger = logging.getLogger(__name__)


def env_figure(name: str, out: Path, seed: int = 0) -> Path:
    """Write ``out/env_<name>.png`` and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    from tqdm.auto import tqdm

    env = make(name)
    base = env.unwrapped
    try:
        rng = np.random.default_rng(seed)
        task = base.sample_task(rng)
        path = rollout(env, task, "geodesic")
        frames = _collect_shard(base, np.random.default_rng([seed, 2]), range(1),
                                CollectCfg(episodes=1, per_context=1), None if task.context
                                is None else task.context[None], tqdm(disable=True))["obs"][0]
        panels = [("start", base.render_state(task.start, task.context)),
                  ("goal", task.goal_image)]
        if task.context_image is not None:
            panels.append(("context", task.context_image))
        panels.append(("geodesic path", base.context_image(task.context)))
        panels += [(f"data t={t}", frames[t]) for t in (0, 8, 16, 25)]
        H = base.cfg.half_size
        fig, axes = plt.subplots(1, len(panels), figsize=(1.45 * len(panels), 1.95), dpi=100)
        for ax, (title, img) in zip(axes, panels):
            ax.imshow(img, extent=(-H, H, -H, H), interpolation="nearest")
            ax.set_title(title, fontsize=7)
            ax.set_xticks([])
            ax.set_yticks([])
            if title == "geodesic path":
                xy = path.states[:, :2]
                ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:red", lw=1)
                ax.plot(*task.start, "o", color="tab:red", ms=3)
                ax.plot(*task.goal, "*", color="tab:green", ms=6)
                if base.one_way is not None:
                    x0, x1, y0, y1 = base.one_way.box
                    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--",
                                           ec="tab:blue", lw=0.8))
                    ax.annotate("", (x0 + 0.5 * (x1 - x0), y0), (x0 + 0.5 * (x1 - x0), y1),
                                arrowprops={"arrowstyle": "->", "color": "tab:blue"})
                ax.set_xlabel(f"{path.steps} steps, {'ok' if path.success else 'failed'}",
                              fontsize=6, labelpad=1)
        fig.suptitle(f"{ENV_IDS[name]} ({task.difficulty} test case)", fontsize=8, y=0.98)
        fig.tight_layout(pad=0.3, rect=(0, 0, 1, 0.92))
        out.mkdir(parents=True, exist_ok=True)
        dest = out / f"env_{name}.png"
        fig.savefig(dest)
        plt.close(fig)
        return dest
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m envs.figures")
    parser.add_argument("out", nargs="?", default="docs/img")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    for name in ENV_IDS:
        print(env_figure(name, Path(args.out), args.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
