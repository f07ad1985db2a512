"""Which figures `elast report --figures` draws from the stored grid and the seed-0 models
(paper appendix D), and the index that lists them for RESULTS.md.

``make_report_figures`` runs one step per figure family; each step skips what its inputs
lack (no stored cases, no bundle) and adds {caption: path relative to docs/} for what it
drew. Episodes are rerun from their stored cases (``elast_cli.planning.replay_cases`` on
the cell's ``planning_settings``: an episode is deterministic under its case seed). The
drawing itself is ``elast_cli.report.figures``. To add a figure, write its drawing function
there and a step here, and add the step to ``STEPS``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from elast_cli.common import bundle_sha
from elast_cli.report.grid import SWEEP_TASK, TASK_GROUPS, Cell, build_grid, model_dir
from elast_cli.report.store import GridStore
from elast_cli.report.tables import aggregate
from training.paths import RUNS_DIR

__all__ = ["FIGURE_INDEX", "FigureRun", "make_report_figures", "drawn_figures",
           "write_figure_index", "STEPS"]

FIGURE_INDEX = "report_figures.json"  # {caption: path relative to docs/}, beside the images


@dataclass
class FigureRun:
    """What every figure step reads and where it writes: the store and its chunking, the
    image folder, the tasks asked for (None: all), the progress callback, and the figures
    drawn so far ({caption: path relative to docs/})."""

    store: GridStore
    img_dir: Path
    cases: int
    chunk: int
    tasks: list[str] | None
    progress: Callable[[str], None]
    figs: dict[str, str]

    def wanted(self, *names: str) -> bool:
        return self.tasks is None or any(t in self.tasks for t in names)

    def add(self, caption: str, path: Path) -> None:
        self.figs[caption] = os.path.relpath(path, self.img_dir.parent)
        self.progress(f"figure {path}")

    def pick(self, cell: Cell, success: bool, n: int) -> list[int]:
        """Up to ``n`` stored cases of ``cell`` that succeeded (or failed)."""
        rows, _ = self.store.cell_rows(cell, self.cases, self.chunk)
        return [r["case"] for r in rows if bool(r["success"]) == success][:n]


def held_out(env: str, episodes: int = 200):
    """A small fresh dataset (seed 10000, as `elast diagnose`), cached under runs/."""
    import envs
    out = RUNS_DIR / "heldout" / env
    envs.collect(env, out, episodes=episodes, seed=10_000, progress=False)
    return envs.load_dataset(out, env)


def sweep_series(run: FigureRun) -> dict[str, list[dict]]:
    """D.6's points: per method, each budget's mean planning time and success over seeds."""
    cells = build_grid(tasks=[SWEEP_TASK], methods=["elast", "cem"])
    series: dict[str, list[dict]] = {"ELAST": [], "CEM": []}
    for (t, name), e in aggregate(run.store, cells, run.cases, run.chunk).items():
        if t != SWEEP_TASK or not e["seeds"]:
            continue
        succ = np.array([v["success"] for v in e["seeds"].values()])
        tm = float(np.mean([v["time_mean"] for v in e["seeds"].values()]))
        point = {"time_s": tm, "success_mean": succ.mean(), "success_std": succ.std()}
        if name == "elast" or name.startswith("elast[n_iter"):
            label = "n_iter=" + (name.split("=")[1].rstrip("]") if "[" in name else "10000")
            series["ELAST"].append({"label": label, **point})
        elif name == "cem" or name.startswith("cem[I="):
            label = name[4:-1] if "[" in name else "I=10,H=50,K=1000"
            series["CEM"].append({"label": label, **point})
    for v in series.values():
        v.sort(key=lambda d: d["time_s"])
    return {k: v for k, v in series.items() if v}


def success_vs_time_step(run: FigureRun) -> None:
    """D.6: success against planning time on the sweep task."""
    from elast_cli.report import figures as rf
    series = sweep_series(run) if run.wanted(SWEEP_TASK) else {}
    if series:
        p = rf.success_vs_time_figure(run.img_dir / "success_vs_time.png", series,
                                      title=f"{SWEEP_TASK}: success against planning time")
        run.add("Success against planning time per query, BlockS-hard (D.6)", p)


def blocks_step(run: FigureRun) -> None:
    """D.1's latent spaces of the BlockS models, then D.9/D.10's successful and failed ELAST
    episodes on BlockS-hard and -medium, drawn over the CPC model's latents."""
    import envs
    from elast_cli.planning import replay_cases
    from elast_cli.report import figures as rf
    from training import load_bundle
    if not run.wanted("BlockS-hard", "BlockS-medium"):
        return
    env = envs.make("BlockS")
    try:
        ds = held_out("BlockS")
        models = {label: load_bundle(model_dir("BlockS", kind, 0)) for kind, label in
                  (("cpc", "CPC"), ("vae", "beta-VAE"), ("vae_dyn", "beta-VAE + dynamics"))
                  if bundle_sha(model_dir("BlockS", kind, 0))}
        if models:
            p = rf.latent_spaces_figure(run.img_dir / "latent_spaces.png", models, ds, env)
            run.add("Latent spaces of the BlockS models, Isomap (D.1)", p)
        cpc = models.get("CPC")
        ref = rf.encode_reference(cpc, ds) if cpc is not None else None
        for task_name in ("BlockS-hard", "BlockS-medium"):
            cell = Cell(task_name, "elast", "", 0)
            for ok, tag in ((True, "successful"), (False, "failed")):
                picked = run.pick(cell, ok, 3)
                if not picked or cpc is None:
                    continue
                eps = replay_cases(cell.planning_settings, picked)
                p = rf.paths_figure(run.img_dir / f"paths_{task_name}_{tag}.png", env, cpc, eps,
                                    title=f"ELAST on {task_name}: {tag} episodes "
                                          f"(cases {picked})", reference=ref)
                run.add(f"{tag.capitalize()} ELAST episodes on {task_name} (D.9/D.10)", p)
    finally:
        env.close()


def failed_episodes_step(run: FigureRun) -> None:
    """D.10 on the other block tasks: failed ELAST episodes (no plan overlay: the reference
    latents would have to be encoded in each case's own context)."""
    import envs
    from elast_cli.planning import replay_cases
    from elast_cli.report import figures as rf
    from training import load_bundle
    for task_name in ("BlockAsym", "BlockParam", "BlockParam8"):
        if not run.wanted(task_name):
            continue
        cell = Cell(task_name, "elast", "", 0)
        picked = run.pick(cell, False, 3)
        if not picked or not bundle_sha(cell.model):
            continue
        eps = replay_cases(cell.planning_settings, picked)
        env = envs.make(cell.env)
        try:
            p = rf.paths_figure(run.img_dir / f"paths_{task_name}_failed.png", env,
                                load_bundle(cell.model), eps,
                                title=f"ELAST on {task_name}: failed episodes (cases {picked})")
        finally:
            env.close()
        run.add(f"Failed ELAST episodes on {task_name} (D.10)", p)


def episodes_step(run: FigureRun) -> None:
    """The other tasks: a successful and a failed ELAST episode (frames) and each first
    plan's tree, images and latents only (their states are joint angles, hand and object
    positions, cable shapes: no one top-down workspace to draw them on)."""
    from elast_cli.planning import replay_cases
    from elast_cli.report import figures as rf
    for task_name in TASK_GROUPS["arm, Metaworld and cable tasks"]:
        cell = Cell(task_name, "elast", "", 0)
        if not run.wanted(task_name) or not bundle_sha(cell.model):
            continue
        picked = [(tag, c) for ok, tag in ((True, "successful"), (False, "failed"))
                  for c in run.pick(cell, ok, 1)]
        if not picked:
            continue
        eps = replay_cases(cell.planning_settings, [c for _, c in picked], keep_observations=True)
        rows = [(f"case {c}", task, ep) for (_, c), (task, ep) in zip(picked, eps)]
        p = rf.episodes_figure(run.img_dir / f"episodes_{task_name}.png", rows,
                               title=f"ELAST on {task_name}, seed-0 model")
        run.add(f"ELAST episodes on {task_name}: frames and the first plan's tree", p)


def trees_step(run: FigureRun) -> None:
    """D.5: ELAST's trees for several p_sparse, on BlockAsym as in Fig. 18 (BlockS-hard
    when there is no BlockAsym model)."""
    import envs
    from elast_cli.report import figures as rf
    from elast_ompl import ElastCfg
    from training import load_bundle
    for name, diff in (("BlockAsym", None), ("BlockS", "hard")):
        if not run.wanted("BlockAsym", "BlockS-hard") or not bundle_sha(model_dir(name)):
            continue
        env = envs.make(name)
        try:
            task = env.unwrapped.sample_task(np.random.default_rng(0), diff)
            m = load_bundle(model_dir(name))
            ref = rf.encode_reference(m, held_out(name))
            p = rf.tree_figure(run.img_dir / f"trees_{name}.png", m, env, task,
                               n_iter=ElastCfg.for_env(name).n_iter, reference=ref)
            run.add(f"ELAST trees on {name} for p_sparse 0, 0.39, 0.78 (D.5)", p)
        finally:
            env.close()
        break


#: the figure steps, in the order RESULTS.md lists their figures
STEPS: tuple[Callable[[FigureRun], None], ...] = (
    success_vs_time_step, blocks_step, failed_episodes_step, episodes_step, trees_step)


def make_report_figures(store: GridStore, img_dir: Path, *, cases: int = 100,
                        chunk: int = 25, progress=print,
                        tasks: list[str] | None = None) -> dict[str, str]:
    """The appendix D figures from the stored grid and the seed-0 models; returns
    {caption: path relative to docs/}. A figure whose inputs are missing is skipped;
    ``tasks`` draws only the figures of those tasks (None: all)."""
    from elast_cli.planning import single_thread
    single_thread()
    img_dir = Path(img_dir)
    img_dir.mkdir(parents=True, exist_ok=True)
    run = FigureRun(store, img_dir, cases, chunk, tasks, progress, {})
    for step in STEPS:
        step(run)
    return run.figs


def drawn_figures(index: Path) -> dict | None:
    """The captions and pictures of the last `--figures` run (RESULTS.md keeps listing
    them when a later run only refreshes the tables), without any picture since deleted."""
    try:
        figs = json.loads(index.read_text())
    except (OSError, ValueError):
        return None
    root = index.parent.parent
    return {cap: p for cap, p in figs.items() if (root / p).exists()} or None


def write_figure_index(index: Path, figs: dict[str, str]) -> None:
    """Replace the figure index atomically."""
    index.parent.mkdir(parents=True, exist_ok=True)
    tmp = index.with_suffix(".tmp")
    tmp.write_text(json.dumps(figs, indent=1))
    tmp.replace(index)
