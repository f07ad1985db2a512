"""Pictures of plans and episodes: start, goal, the tree and path in a 2-D Isomap
projection of the latent space (scikit-learn), and GIFs of executed episodes.

The drawing helpers here (``pyplot``, ``save_figure``, ``isomap_2d``, ``draw_tree``,
``draw_workspace``) are shared with the report figures in ``elast_cli.report.figures``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["isomap_2d", "draw_tree", "draw_workspace", "pyplot", "save_figure",
           "save_plan_figure", "save_episode_gif"]

TREE_EDGE_COLOUR = "#9ab"


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend: figures go to files, never to a display."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path: str | Path, dpi: int = 90) -> Path:
    """Write ``fig`` to ``path`` (making its folder), close it and return the Path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return path


def isomap_2d(fit_points: np.ndarray, *others: np.ndarray, n_fit: int = 1200,
              n_neighbors: int = 10, seed: int = 0):
    """Fit Isomap on (a subsample of) ``fit_points`` and project it and ``others``."""
    from sklearn.manifold import Isomap
    rng = np.random.default_rng(seed)
    sub = fit_points
    if len(sub) > n_fit:
        sub = sub[rng.choice(len(sub), n_fit, replace=False)]
    iso = Isomap(n_neighbors=min(n_neighbors, len(sub) - 1), n_components=2).fit(sub)
    return [iso.transform(x) if len(x) else np.zeros((0, 2)) for x in (fit_points, *others)]


def draw_tree(ax, xy: np.ndarray, parent: np.ndarray, colour: str = TREE_EDGE_COLOUR,
              lw: float = 0.4, zorder: float = 1) -> None:
    """The edges parent -> node of a tree whose nodes lie at ``xy`` (N, 2); ``parent`` (N,)
    with -1 at the root (``TreeSnapshot.parent``)."""
    from matplotlib.collections import LineCollection
    child = np.flatnonzero(parent >= 0)
    segs = np.stack([xy[parent[child]], xy[child]], axis=1)  # (E, 2, 2)
    ax.add_collection(LineCollection(segs, colors=colour, linewidths=lw, zorder=zorder))
    ax.autoscale_view()


def draw_workspace(ax, env, context: np.ndarray | None = None,
                   image: np.ndarray | None = None, ticks: bool = False) -> None:
    """The top-down picture of a block environment (``context_image``: walls, no block, or
    ``image``) in workspace coordinates, x right and y up, so positions plot directly."""
    base = env.unwrapped
    H = base.cfg.half_size
    img = base.context_image(context) if image is None else image
    ax.imshow(img, extent=(-H, H, -H, H), interpolation="nearest", zorder=0)
    ax.set_xlim(-H, H)
    ax.set_ylim(-H, H)
    ax.set_aspect("equal")
    if not ticks:
        ax.set_xticks([])
        ax.set_yticks([])


def save_plan_figure(path: str | Path, model, task, episode, title: str = "") -> Path:
    """start | goal | final state | tree (first plan) and path in Isomap."""
    plt = pyplot()
    plan = episode.plans[0] if episode.plans else None
    fig, ax = plt.subplots(1, 4, figsize=(13, 3.4), gridspec_kw={"width_ratios": [1, 1, 1, 1.6]})
    start = episode.observations[0] if episode.observations else task.goal_image
    last = episode.observations[-1] if episode.observations else task.goal_image
    for a, img, t in zip(ax[:3], (start, task.goal_image, last),
                         ("start", "goal", f"after {episode.steps} steps")):
        a.imshow(img)
        a.set_title(t)
        a.axis("off")
    a = ax[3]
    if plan is not None and len(plan.latents) + len(episode.latents) > 5:
        tree = plan.tree if plan.tree is not None and plan.tree.n_nodes > 3 else None
        executed = np.asarray(episode.latents)
        # stock planners expose no tree: fit the projection on the path and the execution
        fit = tree.states if tree is not None else np.concatenate([plan.latents, executed])
        pts, path_xy, exec_xy = isomap_2d(fit, plan.latents, executed)
        if tree is not None:
            draw_tree(a, pts, tree.parent)
        a.plot(path_xy[:, 0], path_xy[:, 1], color="tab:orange", lw=2, label="first plan")
        a.plot(exec_xy[:, 0], exec_xy[:, 1], color="tab:red", lw=1, ls="--", label="executed")
        a.scatter(*path_xy[0], c="g", s=40, zorder=3, label="start")
        a.scatter(*path_xy[-1], c="k", marker="*", s=80, zorder=3, label="plan end")
        a.legend(fontsize=7, loc="best")
        what = f"tree ({tree.n_nodes} nodes) and path" if tree is not None else "path"
        a.set_title(f"{what}, Isomap; first plan {'exact' if plan.exact else 'approximate'}",
                    fontsize=9)
    else:
        a.text(0.5, 0.5, "nothing to show", ha="center")
    a.set_xticks([])
    a.set_yticks([])
    res = "success" if episode.success else "failure"
    fig.suptitle(f"{title}: {res} in {episode.steps} steps")
    fig.tight_layout()
    return save_figure(fig, path)


def save_image_rows(path: str | Path, rows: list[tuple[str, np.ndarray]], n: int = 10,
                    title: str = "") -> Path:
    """Rows of images, each labelled (e.g. a plan's predicted frames above the frames the
    episode observed at the same steps), at most ``n`` evenly spaced images a row."""
    plt = pyplot()
    width = max(1, min(n, max(len(r) for _, r in rows)))
    fig, axes = plt.subplots(len(rows), width, figsize=(1.3 * width, 1.45 * len(rows)),
                             squeeze=False)
    for (label, imgs), line in zip(rows, axes):
        pick = np.unique(np.linspace(0, len(imgs) - 1, min(width, len(imgs))).round()
                         .astype(int)) if len(imgs) else []
        for j, a in enumerate(line):
            a.set_xticks([])
            a.set_yticks([])
            if j < len(pick):
                a.imshow(imgs[pick[j]])
                a.set_title(f"{pick[j]}", fontsize=7)
            else:
                a.axis("off")
        line[0].set_ylabel(label, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def save_episode_gif(path: str | Path, observations: list[np.ndarray],
                     goal_image: np.ndarray, scale: int = 3, fps: int = 10) -> Path:
    """Each frame: the observation beside the goal image, upscaled."""
    import imageio.v2 as imageio
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = []
    sep = np.full((goal_image.shape[0], 2, 3), 255, np.uint8)
    for obs in observations:
        f = np.concatenate([obs, sep, goal_image], 1)
        frames.append(np.repeat(np.repeat(f, scale, 0), scale, 1))
    imageio.mimsave(path, frames or [goal_image], duration=1.0 / fps, loop=0)
    return path
