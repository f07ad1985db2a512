"""The figures of the evaluation report (paper appendix D), as plain functions.

Each takes already-loaded objects (models, a dataset, an environment, results), writes one
PNG and returns its Path:

=============================  =====  ========================================================
``latent_spaces_figure``       D.1    Isomap of each model's latents, coloured by the true
                                      geodesic distance from one end of the free space
``tree_figure``                D.5    ELAST's tree and path for several p_sparse values
``paths_figure``               D.9    executed trajectories on the workspace, with where the
                                      first plan meant to go
``success_vs_time_figure``     D.6    success rate against planning time, one line per method
``episodes_figure``            D.9    any task: frames of a successful and a failed episode,
                                      each beside its first plan's tree in Isomap
=============================  =====  ========================================================

Quick start (the shipped BlockS model and dataset)::

    import numpy as np, envs, training
    from elast_cli.report import figures as rf

    model = training.load_bundle("models/BlockS")
    ds = envs.load_dataset("data/BlockS", "BlockS")
    env = envs.make("BlockS")
    rf.latent_spaces_figure("figs/latents.png", {"CPC": model}, ds, env)
    task = env.unwrapped.sample_task(np.random.default_rng(0), "hard")
    ref = rf.encode_reference(model, ds, 1500)
    rf.tree_figure("figs/tree.png", model, env, task, reference=ref)

The true-position colour used throughout is ``corridor_progress``: the geodesic distance
(free space for the block's centre) to the end of the free space found by a double sweep;
on BlockS that is a corner at one end of the S, so a latent space that keeps the corridor's
order shows one smooth colour gradient.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from elast_cli.figures import draw_tree, draw_workspace, isomap_2d, pyplot, save_figure

__all__ = ["corridor_end", "corridor_progress", "encode_reference", "episodes_figure",
           "latent_spaces_figure", "paths_figure", "success_vs_time_figure", "tree_figure"]

PROGRESS_CMAP = "viridis"
PATH_COLOUR = "tab:orange"
NODE_COLOUR = "tab:blue"
EXEC_COLOUR = "tab:red"
START_STYLE = {"marker": "o", "c": "tab:green", "s": 45, "edgecolors": "k", "linewidths": 0.6,
               "zorder": 5}
GOAL_STYLE = {"marker": "*", "c": "gold", "s": 140, "edgecolors": "k", "linewidths": 0.6,
              "zorder": 5}
END_STYLE = {"marker": "*", "c": "w", "s": 150, "edgecolors": "k", "linewidths": 0.8,
             "zorder": 5}


# --- true positions -------------------------------------------------------------------
def corridor_end(env, context: np.ndarray | None = None) -> np.ndarray:
    """(2,) an end of the free space: the free cell geodesically furthest from the free cell
    nearest the free space's centroid (one sweep of the double-sweep diameter heuristic).
    On BlockS this is a corner at one end of the S-corridor."""
    base = env.unwrapped
    grid = base.config_grid(context)
    free = grid.cell_centre(np.flatnonzero(grid.main_component.ravel()))
    centre = free[np.argmin(np.linalg.norm(free - free.mean(axis=0), axis=1))]
    d = base.geodesic_distances(free, np.broadcast_to(centre, free.shape), context)
    return free[int(np.argmax(np.where(np.isfinite(d), d, -1.0)))].astype(np.float64)


def corridor_progress(env, positions: np.ndarray, context: np.ndarray | None = None,
                      end: np.ndarray | None = None) -> np.ndarray:
    """Geodesic distance (N,) float64 from each block position (N, 2) to ``end`` (None:
    ``corridor_end``); NaN where unreachable."""
    end = corridor_end(env, context) if end is None else np.asarray(end, np.float64)
    pos = np.asarray(positions, np.float64).reshape(-1, 2)
    d = env.unwrapped.geodesic_distances(pos, np.broadcast_to(end, pos.shape), context)
    return np.where(np.isfinite(d), d, np.nan)


def _progress_field(env, context: np.ndarray | None, end: np.ndarray) -> np.ndarray:
    """``corridor_progress`` on every configuration-grid cell, as an image: (G, G) with row 0
    at the top (y = +H), NaN outside the free space."""
    grid = env.unwrapped.config_grid(context)
    flat = np.flatnonzero(grid.mask.ravel())
    field = np.full(grid.cells * grid.cells, np.nan)
    field[flat] = corridor_progress(env, grid.cell_centre(flat), context, end)
    return field.reshape(grid.cells, grid.cells).T[::-1]  # mask[i, j]: x index i, y index j


def _first_context(dataset):
    """(episodes, context_image, context_params) of the dataset's first context (all
    episodes and None, None for an unparameterised dataset)."""
    if dataset.context_index is None:
        return np.arange(dataset.n_episodes), None, None
    c = int(dataset.context_index[0])
    return (np.flatnonzero(dataset.context_index == c), dataset.context_images[c],
            dataset.context_params[c])


def encode_reference(model, dataset, n_points: int = 1500, seed: int = 0,
                     batch: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """Encode a random subsample of a dataset's frames.

    For a dataset with contexts only the first context's frames are used, the model bound
    to its context image.

    Returns:
        latents (N, D) float32 and the true block positions (N, 2) float32, N <= n_points.
    """
    eps, ctx_image, _ = _first_context(dataset)
    model = model.bind_context(ctx_image)
    t1 = dataset.obs.shape[1]
    rng = np.random.default_rng(seed)
    flat = np.sort(rng.choice(len(eps) * t1, min(n_points, len(eps) * t1), replace=False))
    e, t = eps[flat // t1], flat % t1
    z = np.concatenate([np.asarray(model.encode(dataset.obs[e[i:i + batch], t[i:i + batch]]),
                                   np.float32) for i in range(0, len(e), batch)])
    return z, dataset.states[e, t, :2].astype(np.float32)


def _nearest(reference: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Index (M,) of the nearest reference row (N, D) to each query row (M, D)."""
    from sklearn.neighbors import NearestNeighbors
    return NearestNeighbors(n_neighbors=1).fit(reference).kneighbors(
        queries, return_distance=False)[:, 0]


def _no_ticks(ax) -> None:
    ax.set_xticks([])
    ax.set_yticks([])


def _progress_norm(values: np.ndarray):
    from matplotlib.colors import Normalize
    return Normalize(0.0, float(np.nanmax(values)) if np.isfinite(values).any() else 1.0)


# --- D.1: latent spaces ---------------------------------------------------------------
def latent_spaces_figure(path: str | Path, models: Mapping[str, object], dataset, env,
                         n_points: int = 1500, seed: int = 0) -> Path:
    """Appendix D.1 (Fig. 11/12): does each model's latent space keep the corridor's order?

    The first panel is the legend: the workspace with every free block position coloured by
    its geodesic distance to the corridor end (star). Each further panel is one model: the
    same ``n_points`` dataset frames, encoded, projected to 2-D by Isomap and coloured by
    the true geodesic distance of their block position; the star marks the frame nearest
    the corridor end. Two rank correlations (Spearman) head each panel: "Isomap rho", of
    the 2-D distance from that frame against the geodesic distance (near 1 when the
    projection unrolls the corridor in order; Isomap follows the latent neighbourhood
    graph, so it reads the topology), and "latent rho", of latent against true-position
    Euclidean distance over random frame pairs (``elast diagnose``'s
    latent_position_spearman: the global metric that the planner's radii rely on).

    Args:
        models: name -> LatentModel, e.g. {"CPC": ..., "beta-VAE": ...}, one panel each.
        dataset: an ``envs.Dataset`` of the environment (first context only, if it has any).
        env: the environment (for the geodesics and the workspace picture).
    """
    from scipy.stats import spearmanr

    from elast_cli.diagnose import latent_position_spearman

    plt = pyplot()
    _, _, ctx = _first_context(dataset)
    end = corridor_end(env, ctx)
    field = _progress_field(env, ctx, end)
    norm = _progress_norm(field)
    n = len(models) + 1
    fig, axes = plt.subplots(1, n, figsize=(3.0 * n + 0.6, 3.4), squeeze=False)
    axes = axes[0]
    ax = axes[0]
    draw_workspace(ax, env, ctx)
    H = env.unwrapped.cfg.half_size
    ax.imshow(np.ma.masked_invalid(field), extent=(-H, H, -H, H), cmap=PROGRESS_CMAP,
              norm=norm, interpolation="nearest", zorder=1)
    ax.scatter(*end, **END_STYLE)
    ax.set_title("true position (legend)", fontsize=9)
    for k, (name, model) in enumerate(models.items(), start=1):
        z, pos = encode_reference(model, dataset, n_points, seed)
        geo = corridor_progress(env, pos, ctx, end)
        (xy,) = isomap_2d(z, n_fit=len(z), seed=seed)
        i_end = int(np.argmin(np.linalg.norm(pos - end, axis=1)))
        ok = np.isfinite(geo)
        rho = spearmanr(np.linalg.norm(xy - xy[i_end], axis=1)[ok], geo[ok]).statistic
        rho_z = latent_position_spearman(z, pos, 4000, np.random.default_rng(seed))
        ax = axes[k]
        order = np.argsort(-np.nan_to_num(geo, nan=-1.0))  # the near end drawn on top
        ax.scatter(xy[order, 0], xy[order, 1], c=geo[order], cmap=PROGRESS_CMAP, norm=norm,
                   s=5, linewidths=0, plotnonfinite=True)
        ax.scatter(*xy[i_end], **END_STYLE)
        ax.set_title(f"{name}\nIsomap \u03c1 = {rho:.2f}, latent \u03c1 = {rho_z:.2f}",
                     fontsize=9)
        _no_ticks(ax)
    fig.suptitle(f"{env.unwrapped.name}: Isomap of {len(z)} encoded dataset frames, coloured "
                 "by the true geodesic distance to the corridor end (star)", fontsize=9)
    fig.text(0.5, 0.015, "Isomap \u03c1: Spearman of the 2-D distance from the star against the "
             "geodesic distance.   latent \u03c1: Spearman of latent against position distance, "
             "random frame pairs.", ha="center", fontsize=7, color="0.3")
    fig.tight_layout(rect=(0, 0.04, 0.94, 0.97))
    cax = fig.add_axes((0.95, 0.17, 0.012, 0.62))
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=PROGRESS_CMAP), cax=cax,
                 label="geodesic distance (units)")
    return save_figure(fig, path, dpi=110)


# --- D.5: trees for several p_sparse --------------------------------------------------
def tree_figure(path: str | Path, model, env, task, p_sparse_values: Sequence[float] = (
        0.0, 0.39, 0.78), n_iter: int = 5000, seed: int = 0, *,
        reference: tuple[np.ndarray, np.ndarray] | None = None, cfg=None,
        p_goal: float = 0.02) -> Path:
    """Appendix D.5 (Fig. 18): ELAST's tree for one query, one panel per p_sparse.

    Each panel plans the same query (the encoded ``task.start`` to the encoded goal image)
    with p_goal = ``p_goal``, p_sparse from ``p_sparse_values`` and p_uniform = 1 - p_goal -
    p_sparse, and draws the tree's nodes (blue) and edges (thin), the returned path
    (orange), the start (green) and z_goal (gold star). All panels share one Isomap, fitted
    on ``reference`` latents together with the trees' nodes; the reference frames are drawn
    in grey, light to dark along the corridor (``corridor_progress``).

    Args:
        task: an ``envs.Task``; the model is bound to its context image.
        reference: (latents (N, D), positions (N, 2)) from ``encode_reference``; None fits
            the projection on the trees alone.
        cfg: the base ElastCfg (None: the defaults); n_iter, seed and the three
            probabilities are set here.
    """
    from elast_ompl.planner.cfg import ElastCfg
    from elast_ompl.planner.search import plan

    plt = pyplot()
    base = env.unwrapped
    model = model.bind_context(task.context_image)
    z_start, z_goal = np.asarray(model.encode(np.stack(
        [base.render_state(task.start, task.context), task.goal_image])), np.float32)
    cfg = cfg if cfg is not None else ElastCfg()
    plans = []
    for ps in p_sparse_values:
        pu = round(1.0 - p_goal - ps, 9)
        plans.append(plan(model, z_start, z_goal, cfg.replace(
            n_iter=n_iter, seed=seed, p_goal=p_goal, p_sparse=ps, p_uniform=pu)))
    ref_z = np.zeros((0, z_start.shape[0]), np.float32) if reference is None else reference[0]
    parts = [ref_z, *(r.tree.states for r in plans), np.stack([z_start, z_goal])]
    xy_all = isomap_2d(np.concatenate(parts), seed=seed)[0]
    xy = np.split(xy_all, np.cumsum([len(p) for p in parts])[:-1])
    ref_xy, tree_xy, sg_xy = xy[0], xy[1:-1], xy[-1]
    n = len(plans)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.9), squeeze=False, sharex=True,
                             sharey=True)
    geo = None if reference is None else corridor_progress(env, reference[1], task.context)
    for ax, ps, res, txy in zip(axes[0], p_sparse_values, plans, tree_xy):
        if geo is not None:
            ax.scatter(ref_xy[:, 0], ref_xy[:, 1], c=np.nan_to_num(geo, nan=0.0), cmap="Greys",
                       vmin=-0.6 * np.nanmax(geo), vmax=1.3 * np.nanmax(geo), s=4,
                       linewidths=0, zorder=0)
        draw_tree(ax, txy, res.tree.parent, colour="#7f9fbf", lw=0.35, zorder=1)
        ax.scatter(txy[:, 0], txy[:, 1], s=2, c=NODE_COLOUR, linewidths=0, zorder=2)
        pxy = txy[_nearest(res.tree.states, res.latents)]  # path states are tree nodes...
        if res.exact:
            pxy[-1] = sg_xy[1]  # ...but the last of an exact path, z_goal
        ax.plot(pxy[:, 0], pxy[:, 1], color=PATH_COLOUR, lw=2, zorder=3)
        ax.scatter(*sg_xy[0], **START_STYLE)
        ax.scatter(*sg_xy[1], **GOAL_STYLE)
        ax.set_title(f"p_sparse = {ps:.2f}: {res.n_nodes} nodes\n{res.status.value}, "
                     f"{len(res.latents)} states, cost {res.cost:.3g}", fontsize=9)
        _no_ticks(ax)
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color=NODE_COLOUR, marker=".", ls="-", lw=0.5, label="tree"),
               Line2D([], [], color=PATH_COLOUR, lw=2, label="path"),
               Line2D([], [], ls="", marker="o", mfc="tab:green", mec="k", label="start"),
               Line2D([], [], ls="", marker="*", mfc="gold", mec="k", ms=10, label="goal")]
    if reference is not None:
        handles.append(Line2D([], [], ls="", marker=".", color="grey", label=(
            "data frames (darker: geodesically further from the corridor end)")))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8,
               frameon=False)
    fig.suptitle(f"{base.name} {task.difficulty} query, n_iter = {n_iter}, p_goal = {p_goal}: "
                 "tree and path in Isomap", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    return save_figure(fig, path, dpi=110)


# --- D.9/D.10: executed paths ---------------------------------------------------------
def paths_figure(path: str | Path, env, model, cases: Sequence[tuple[object, object]],
                 title: str = "", *,
                 reference: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
    """Appendix D.9/D.10: one row per episode, successful or not.

    Columns: the start image, the goal image, and the workspace seen from above with the
    true executed trajectory (red, from ``info["state"][:2]``), the start (green), the goal
    (gold star, with the success radius dashed) and the replanning points (black ticks).
    With ``reference``, the first plan is drawn too (orange, dashed): each planned latent
    is replaced by the true position of its nearest reference frame in latent space, which
    shows where the plan meant to go (no decoder exists).

    Args:
        cases: (envs.Task, EpisodeResult) pairs.
        model: the LatentModel whose latent space ``reference`` is in (checked against it).
        reference: (latents (N, D), positions (N, 2)) from ``encode_reference``.
    """
    plt = pyplot()
    base = env.unwrapped
    if reference is not None and reference[0].shape[1] != int(model.latent_dim):
        raise ValueError(f"reference latents have {reference[0].shape[1]} dimensions, the "
                         f"model {model.latent_dim}: encode the reference with this model")
    n = max(len(cases), 1)
    fig, axes = plt.subplots(n, 3, figsize=(7.8, 2.3 * n + 0.4), squeeze=False,
                             gridspec_kw={"width_ratios": [1, 1, 1.15]})
    for row, (task, ep) in zip(axes, cases):
        start_img = (ep.observations[0] if ep.observations
                     else base.render_state(task.start, task.context))
        for ax, img, name in zip(row[:2], (start_img, task.goal_image), ("start", "goal")):
            ax.imshow(img, interpolation="nearest")
            ax.set_title(name, fontsize=8)
            _no_ticks(ax)
        verdict = "success" if ep.success else f"failure ({ep.end_reason})"
        first = f"\nfirst plan {ep.plans[0].status.value}" if ep.plans else ""
        row[0].set_ylabel(f"{task.difficulty}: {verdict}\n{ep.steps} steps, "
                          f"{len(ep.plans)} plans{first}", fontsize=7.5)
        ax = row[2]
        draw_workspace(ax, env, task.context)
        xy = np.vstack([np.asarray(task.start, np.float64)[None]]
                       + [np.asarray(i["state"][:2], np.float64)[None] for i in ep.infos])
        if reference is not None and ep.plans:
            planned = reference[1][_nearest(reference[0], ep.plans[0].latents)]
            ax.plot(planned[:, 0], planned[:, 1], ls="--", color=PATH_COLOUR, lw=1.3,
                    marker=".", ms=3, zorder=2,
                    label="first plan\n(nearest data frames)")
        ax.plot(xy[:, 0], xy[:, 1], color=EXEC_COLOUR, lw=1.3, zorder=3, label="executed")
        replans = [s for s in ep.plan_steps[1:] if s < len(xy)]
        if replans:
            ax.scatter(xy[replans, 0], xy[replans, 1], marker="x", c="k", s=14,
                       linewidths=0.8, zorder=4, label="replan")
        ax.add_patch(plt.Circle(task.goal, base.cfg.goal_tol, fill=False, ls="--", lw=0.8,
                                ec="k", zorder=4))
        ax.scatter(*task.start, **{**START_STYLE, "s": 30})
        ax.scatter(*task.goal, **{**GOAL_STYLE, "s": 90})
        ax.set_title("true trajectory", fontsize=8)
    if cases:
        axes[0, 2].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                          frameon=False, borderaxespad=0.0)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.97 if title else 1))
    return save_figure(fig, path, dpi=110)


def episodes_figure(path: str | Path, cases: Sequence[tuple[str, object, object]],
                    title: str = "", n_frames: int = 6) -> Path:
    """Any task, images only: one row per episode, ``n_frames`` observations evenly spaced
    from the start to the last step, the goal image, then the first plan's tree and path
    and the executed latents in a 2-D Isomap of the tree (stock planners: of the path).

    Args:
        cases: (label, envs.Task, EpisodeResult) triples; the episodes must have been run
            with ``keep_observations`` (``replay_cases(..., keep_observations=True)``).
    """
    plt = pyplot()
    n = max(len(cases), 1)
    fig, axes = plt.subplots(n, n_frames + 2, figsize=(1.45 * (n_frames + 1) + 3.0,
                                                       1.9 * n + 0.5), squeeze=False,
                             gridspec_kw={"width_ratios": [1] * (n_frames + 1) + [1.9]})
    for row, (label, task, ep) in zip(axes, cases):
        obs = ep.observations or [task.goal_image]
        idx = np.unique(np.linspace(0, len(obs) - 1, n_frames).round().astype(int))
        for ax in row[:n_frames + 1]:
            _no_ticks(ax)
            ax.axis("off")
        for ax, i in zip(row, idx):
            ax.imshow(obs[i], interpolation="nearest")
            ax.set_title(f"t={i}", fontsize=7)
        row[n_frames].imshow(task.goal_image, interpolation="nearest")
        row[n_frames].set_title("goal", fontsize=7)
        verdict = "success" if ep.success else f"failure ({ep.end_reason})"
        row[0].text(-0.12, 0.5, f"{label}\n{verdict}\n{ep.steps} steps, {len(ep.plans)} plans",
                    transform=row[0].transAxes, ha="right", va="center", fontsize=7)
        ax = row[-1]
        _no_ticks(ax)
        plan = ep.plans[0] if ep.plans else None
        executed = np.asarray(ep.latents)
        if plan is None or len(plan.latents) + len(executed) < 6:
            ax.text(0.5, 0.5, "no plan to show", ha="center", va="center", fontsize=7)
            continue
        tree = plan.tree if plan.tree is not None and plan.tree.n_nodes > 3 else None
        fit = tree.states if tree is not None else np.concatenate([plan.latents, executed])
        pts, path_xy, exec_xy = isomap_2d(fit, plan.latents, executed)
        if tree is not None:
            draw_tree(ax, pts, tree.parent, lw=0.3)
        ax.plot(path_xy[:, 0], path_xy[:, 1], color=PATH_COLOUR, lw=1.6, label="first plan")
        ax.plot(exec_xy[:, 0], exec_xy[:, 1], color=EXEC_COLOUR, lw=1.0, ls="--",
                label="executed")
        ax.scatter(*path_xy[0], **{**START_STYLE, "s": 25})
        ax.scatter(*path_xy[-1], **{**END_STYLE, "s": 60})
        what = f", {tree.n_nodes} nodes" if tree is not None else ""
        ax.set_title(f"first plan, {plan.status.value}{what} (Isomap)", fontsize=7)
        ax.legend(fontsize=5.5, loc="best", frameon=False)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0.08, 0, 1, 0.95 if title else 1))
    return save_figure(fig, path, dpi=100)


# --- D.6: success against planning time -----------------------------------------------
def success_vs_time_figure(path: str | Path, series: Mapping[str, Sequence[Mapping]],
                           title: str = "") -> Path:
    """Appendix D.6 (Fig. 19): success rate (mean +- std over seeds) against the mean
    planning time per query (log scale), one line per method, each point annotated with
    its budget label.

    Args:
        series: method name -> list of {"label": str, "time_s": float, "success_mean":
            float, "success_std": float}, e.g. {"ELAST": [{"label": "n_iter=5000", ...}],
            "CEM": [{"label": "I=10,H=50,K=1000", ...}]}.
    """
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    labels, all_t = [], []
    for k, (name, points) in enumerate(series.items()):
        pts = sorted(points, key=lambda p: float(p["time_s"]))
        t = np.array([max(float(p["time_s"]), 1e-6) for p in pts])
        m = np.array([float(p["success_mean"]) for p in pts])
        s = np.array([float(p.get("success_std", 0.0)) for p in pts])
        all_t.extend(t)
        colour = f"C{k}"
        ax.errorbar(t, m, yerr=s, color=colour, marker="o", ms=4, lw=1.2, capsize=3,
                    label=name)
        for j, (x, y, p) in enumerate(zip(t, m, pts)):
            dy = 9 if (j + k) % 2 == 0 else -9  # alternate above and below the line
            labels.append(ax.annotate(str(p["label"]), (x, y), xytext=(5, dy),
                                      textcoords="offset points", fontsize=6.5,
                                      color=colour, va="center"))
    ax.set_xscale("log")
    if all_t:
        lo, hi = min(all_t), max(all_t)
        ax.set_xlim(lo / 1.5, hi * 2.5)  # room for the labels right of the last points
        fmt = FuncFormatter(lambda v, _: f"{v:g}")
        ax.xaxis.set_major_formatter(fmt)
        if hi / lo < 30:  # under ~1.5 decades the decades alone give too few ticks
            ax.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
            ax.xaxis.set_minor_formatter(fmt)
        else:
            ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_ylim(-0.05, 1.08)
    ax.set_xlabel("mean planning time per query (s)")
    ax.set_ylabel("success rate")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    _separate_labels(fig, labels)
    return save_figure(fig, path, dpi=110)


def _separate_labels(fig, labels: list, step: float = 7.0, tries: int = 12) -> None:
    """Move annotations away from their point (in the direction of their offset) until none
    overlaps one placed before it."""
    renderer = fig.canvas.get_renderer()
    placed = []
    for a in labels:
        for _ in range(tries):
            box = a.get_window_extent(renderer)
            if not any(box.overlaps(b) for b in placed):
                break
            x, y = a.xyann
            a.xyann = (x, y + step * (1 if y >= 0 else -1))
        placed.append(a.get_window_extent(renderer))
