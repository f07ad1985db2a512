"""What the stored grid is written as: docs/RESULTS.md's Markdown tables, and the OMPL
benchmark logs of Planner Arena.

``aggregate`` reduces the stored chunks to per-seed statistics of every (task, cell name);
``write_results_md`` writes the introduction, one table per measure and group of task
columns, the ablation, learned-proposal and D.6 sweep tables, the figures and the command
behind every row. A cell with fewer than all seeds says which it has; one not run says so
and is never estimated.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from elast_cli.report.grid import (
    ABLATION_GRID,
    CEM_SWEEP,
    ELAST_SWEEP,
    MAIN_METHODS,
    METHOD_TITLES,
    SAMPLER_VARIANTS,
    SEEDS,
    SWEEP_TASK,
    TASK_GROUPS,
    TASKS,
    Cell,
    Chunk,
    repo_relative,
)
from elast_cli.report.store import GridStore

__all__ = ["aggregate", "cell_stats", "write_results_md", "results_md", "write_planner_arena",
           "SHORTFALLS"]

#: tasks whose ELAST row falls short, and why (measured, docs/MODELS.md); RESULTS.md says it
SHORTFALLS: dict[str, str] = {
    "Button": "29 +- 3 % over three seeds (26, 28, 33); its seed-0 model solves 5 of 20 "
              "validation cases with Drawer's settings "
              "(held expansions, step cost, goal proposal, plan executor; its defaults now), 0 "
              "of 20 with the paper's. Its first dataset barely covered the start "
              "box every plan begins in (1.7 % of the states); the second, with 40 % of its "
              "episodes recorded from the start (`start_share`), covers it (6.7 %) but its "
              "latent still ranks states poorly (Spearman 0.24 against the state distance, "
              "one-step error 0.50 d_avg; docs/MODELS.md, \"Button: the start box\"), and "
              "neither a longer-trained encoder (5000 iterations: 4 of 40 validation cases "
              "against 11) nor the progress executor (64 of 160 against 53, p = 0.21) nor "
              "replanning every 10 steps (20 of 80 against 22) changed that. Of "
              "its baselines on seed 0, CPC-CEM, collocation and CPC-GCBC solve none, visual "
              "GCBC 10 % and OMPL RRT 5 of the first 25 cases (a chunk of 25 took about 28 "
              "minutes here), below ELAST's 26 % on that seed.",
    "Drawer": "45 +- 4 % over three seeds with held expansions, a step cost, the goal "
              "proposal and the plan executor (its defaults, set on validation cases: 14 of "
              "20, against 0 of 20 with the paper's settings); its failures run out of Table "
              "6's steps short of the closed drawer (the episodes figure shows one). Its latent "
              "ranks states poorly (Spearman 0.18 against the state distance, one-step error "
              "0.45 d_avg), as Button's does (docs/MODELS.md, \"Button and Drawer\").",
    "Hammer": "far below the other tasks. Its model of the tracking hand (with an own "
              "scripted grasp: docs/ENVIRONMENTS.md, \"Hammer's grasp\") is the best "
              "Metaworld model (one-step error 0.33 d_avg, latent against state 0.92), but "
              "the plans rarely make the grasp: the hand comes down by the handle and rises "
              "again without it (the episodes figure shows one). The goal proposal is what "
              "plans at all: uniform actions solve none at the same budget, 11 points below; "
              "three times the budget (n_iter 30000, chosen on validation cases: 9 of 40 "
              "against 3 of 40) raised the test cells from 7 +- 3 to 11 +- 4 %. The data has "
              "few grasps from the start box (docs/MODELS.md, \"Hammer\"). Of its baselines "
              "seed 0's CPC-GCBC (3 %), visual GCBC (0 %) and 50 CEM cases (0 of 50) are run, "
              "below ELAST's 9 % on that seed.",
    "Cable": "8 +- 1 % over three seeds (7, 9, 7): the plans do not reach the goal from "
             "more than a few steps away. A query started on the reference path 2-4 steps "
             "before the goal reaches it, from 16 steps none does at any budget (n_iter 5000 "
             "to 50000), and the ensemble's predictions, chained along such a path, drift "
             "5-7 d_avg from the frames' latents; so the episodes end with the end near the "
             "goal's and the cable round the wrong side of a post (the episodes figure "
             "shows one). Nine planner settings, dynamics trained on their own rollouts and "
             "a wider, coloured drawing of the cable were tried on validation cases and "
             "solve 0-1 of 20 each (docs/MODELS.md, \"Cable: how far a plan reaches\"). "
             "OMPL's RRT, EST and KPIECE1 on the same model and budget solve about as few "
             "(5-6 % over three seeds): on Cable the model, not the search, is the limit.",
    "CableParam": "0 +- 0 % over three seeds: none of the 300 test cases, and the "
                  "stock planners on the same model and budget solve none either. Its "
                  "models, trained like Cable's with the posts' layout read through the "
                  "context autoencoder, have Cable's failure with a larger one-step error "
                  "(0.49 d_avg against 0.44): the episodes end with the cable's end at the "
                  "goal's and the cable on the wrong side of a post (the episodes figure "
                  "shows one), the first query 6 d_avg short of the goal (docs/MODELS.md, "
                  "\"CableParam\"); Cable's analysis of where its plans stop applies.",
}

Agg = dict[tuple[str, str], dict]


def cell_stats(rows: list[dict]) -> dict:
    """Success rate, steps of the successes, median and mean planning time of case rows."""
    succ = [r["success"] for r in rows]
    steps = [r["steps"] for r in rows if r["success"]]
    times = [t for r in rows for t in r["planning_times"]]
    return {"n": len(rows), "success": float(np.mean(succ)) if succ else math.nan,
            "steps": float(np.mean(steps)) if steps else math.nan,
            "time_median": float(np.median(times)) if times else math.nan,
            "time_mean": float(np.mean(times)) if times else math.nan}


def aggregate(store: GridStore, cells: list[Cell], cases: int, chunk: int) -> Agg:
    """(task, name) -> {"seeds": {seed: stats of a complete cell}, "partial": {seed: cases
    stored of an incomplete one}, "cmd": the seed-0 command of all its cases}."""
    out: Agg = {}
    for c in cells:
        rows, _ = store.cell_rows(c, cases, chunk)
        e = out.setdefault((c.task, c.name), {
            "seeds": {}, "partial": {},
            "cmd": Chunk(dataclasses.replace(c, seed=0), 0, cases).command})
        if len(rows) == cases:
            e["seeds"][c.seed] = cell_stats(rows)
        elif rows:
            e["partial"][c.seed] = len(rows)
    return out


def fmt_success(e: dict | None, n_seeds: int) -> str:
    """Success in percent, mean +- std over seeds, saying which seeds a cell has."""
    if e is None or not e["seeds"]:
        if e and e["partial"]:
            done = ", ".join(f"s{s}: {n} cases" for s, n in e["partial"].items())
            return f"running ({done})"
        return "not run"
    v = np.array([s["success"] for s in e["seeds"].values()]) * 100
    txt = f"{v.mean():.0f} +- {v.std():.0f}" if len(v) > 1 else f"{v[0]:.0f}"
    if len(v) < n_seeds:
        txt += f" ({len(v)}/{n_seeds} seeds: {','.join(f's{s}' for s in sorted(e['seeds']))})"
    return txt


def fmt_num(e: dict | None, key: str, fmt: str) -> str:
    """The mean over seeds of one statistic ("-": none)."""
    if e is None or not e["seeds"]:
        return "-"
    v = [s[key] for s in e["seeds"].values() if not math.isnan(s[key])]
    return format(float(np.mean(v)), fmt) if v else "-"


def table(agg: Agg, title: str, names: list[tuple[str, str]], fmt: Callable,
          cols: list[str]) -> list[str]:
    """A Markdown table: a row per (cell name, label), a column per task ("n/a": the grid
    has no such cell)."""
    lines = [f"## {title}", "", "| method | " + " | ".join(cols) + " |",
             "|---|" + "---|" * len(cols)]
    for name, label in names:
        cells_txt = [fmt(agg.get((t, name))) if (t, name) in agg else "n/a" for t in cols]
        lines.append(f"| {label} | " + " | ".join(cells_txt) + " |")
    return lines + [""]


def intro(store: GridStore, n_cells: int, n_full: int, cases: int, chunk: int, n_seeds: int,
          command: str) -> list[str]:
    """RESULTS.md's opening: where it comes from, the protocol, the budgets."""
    return [
        "# Results: ELAST against its baselines and ablations",
        "",
        f"Generated by `{command}` (elast_cli/report/) from the stored grid in "
        f"`{repo_relative(store.root)}`; rerun it to resume or refresh. Protocol (issue 5, "
        "appendix "
        f"B/C/D): {cases} test cases per cell (the same cases for every method: case i is "
        "`sample_task(default_rng(i))`), success by the simulator's true state within the "
        "Table 6 step limit, models trained with the **quick** profile (docs/MODELS.md), "
        f"{n_seeds} training seeds per environment (a seed is a separately trained bundle: "
        "`models/<Env>` is seed 0, `models/<Env>_s1`, `models/<Env>_s2`). Success is the mean "
        "+- standard deviation over seeds of the per-seed success rate, in percent. A cell "
        "with fewer seeds says which; a cell not run is marked so and never estimated.",
        "",
        f"Filled: {n_full} (cell, seed) results of {n_cells}.",
        "",
        "Each row's number comes from the `elast evaluate` command listed under the tables "
        "(shown for training seed 0; seeds 1 and 2 use the `_s1`, `_s2` bundles; `elast "
        f"report` runs it in chunks of {chunk} cases with `--first-case`). Every method has a "
        "deterministic budget, recorded in each chunk: ELAST n_iter candidate expansions a "
        "query (Table 3's, per environment; `n_iter` in the chunk), OMPL's stock planners "
        "the same model steps: n_iter propagations of the same model, times the mean "
        "control duration where a task holds its expansions for several steps (no "
        "wall-clock cap), CEM and "
        "collocation their Table 7 iterations x candidates, PlaNet Table 7's CEM on its own "
        "model, LatCo its Adam steps, HTM its hallucinations a plan, the goal-conditioned "
        "policies one forward pass a step. PlaNet, LatCo and HTM learn their own models from "
        "the same dataset (docs/BASELINES.md, \"PlaNet, LatCo and HTM\"). "
        "Planning times are wall-clock seconds on the machine that ran the chunk (each chunk "
        "records its host), one thread per task; on a shared machine they carry its load, so "
        "compare them within a table rather than with other runs.",
        "",
        "BlockParam, BlockParam8 and PlanarArm, whose obstacles change from episode to "
        "episode, run "
        "with the MPC loop's execution feedback on, their default (`--feedback`, "
        "docs/PLANNER.md): for every method that plans on the model (ELAST, CEM, "
        "collocation, the stock planners) a step that fell far short of the prediction "
        "blocks that transition for the rest of the episode; the goal-conditioned policies, "
        "PlaNet, LatCo and HTM have no CPC model to correct. The other tasks run the paper's "
        "loop (feedback off); "
        "BlockParam's paper's-loop cells are kept in results/paper_loop (docs/BASELINES.md). "
        "BlockParam8's models also read the context image's window around the block "
        "(`context_glimpse`, docs/MODELS.md \"BlockParam8\").",
        "",
        "The tree planners (ELAST, RRT, EST, KPIECE1) follow a plan with the task's "
        "executor (`--executor`): the paper's policy executor on the block tasks, Reach, "
        "Cable and CableParam; on PlanarArm the progress executor, each step the sampled "
        "action that the model predicts lands furthest along the path (ours, chosen on "
        "validation cases: docs/PLANNER.md, \"The progress executor\"); on Button, Drawer "
        "and Hammer the plan's own actions.",
        "",
        "Every default chosen by looking at outcomes (budgets, tolerances, feedback, training "
        "overrides) was chosen, or checked again, on validation cases (case seeds 1000 and "
        "above), never on these test cases: docs/PLANNER.md, \"Defaults checked on "
        "validation cases\". The arm, Metaworld and cable rows use the same protocol; a cell "
        "marked not run has no stored result yet.",
        "",
        *[f"**{task}**: {note}" + "\n" for task, note in SHORTFALLS.items()],
    ]


def method_tables(agg: Agg, tasks: list[str], n_seeds: int) -> list[str]:
    """Success, steps and planning time of the main methods, per group of task columns."""
    mains = [(m, METHOD_TITLES[m]) for m in MAIN_METHODS if any(n == m for _, n in agg)]
    lines: list[str] = []
    for group, group_tasks in TASK_GROUPS.items():
        cols = [t for t in group_tasks if t in tasks]
        if not cols:
            continue
        lines += table(agg, f"Success rate (%), {group}", mains,
                       lambda e: fmt_success(e, n_seeds), cols)
        lines += table(agg, f"Steps to success (mean over successful episodes and seeds), "
                       f"{group}", mains, lambda e: fmt_num(e, "steps", ".1f"), cols)
        lines += table(agg, f"Planning time per query (s, median over queries; mean over "
                       f"seeds), {group}", mains, lambda e: fmt_num(e, "time_median", ".3g"),
                       cols)
    return lines


def ablation_tables(agg: Agg, tasks: list[str], n_seeds: int) -> list[str]:
    """ELAST against its ablations (appendix D.1-D.5), then against the learned proposal."""
    ablations = {a: v for a, v in ABLATION_GRID.items() if a not in SAMPLER_VARIANTS}
    abl = [("elast", "ELAST")] + [(f"elast[{a}]", t) for a, (_, t) in ablations.items()
                                  if any(n == f"elast[{a}]" for _, n in agg)]
    abl_tasks = [t for t in tasks if any(t in ts for ts, _ in ablations.values())]
    lines = table(agg, "Ablations of ELAST: success rate (%)", abl,
                  lambda e: fmt_success(e, n_seeds), abl_tasks)
    lines += table(agg, "Ablations of ELAST: steps to success", abl,
                   lambda e: fmt_num(e, "steps", ".1f"), abl_tasks)
    v_tasks = [t for t in tasks if any(t in ABLATION_GRID[v][0] for v in SAMPLER_VARIANTS)]
    rows = [("elast", "ELAST, the task's default sampler (below)")] + [
        (f"elast[{v}]", ABLATION_GRID[v][1]) for v in SAMPLER_VARIANTS
        if any(n == f"elast[{v}]" for _, n in agg)]
    if v_tasks and len(rows) > 1:
        lines += table(agg, "Action samplers: success rate (%)", rows,
                       lambda e: fmt_success(e, n_seeds), v_tasks)
        lines += table(agg, "Action samplers: steps to success", rows,
                       lambda e: fmt_num(e, "steps", ".1f"), v_tasks)
        lines += ["Each task's default sampler (`PLANNER_DEFAULTS`; \"learned_goal\" is the "
                  "proposal given the latent goal too): " + ", ".join(
                      f"{t} {Cell(t, 'elast').sampler}" for t in v_tasks) + ".", ""]
    return lines


def sweep_table(agg: Agg, n_seeds: int) -> list[str]:
    """D.6: success and planning time of each budget of the ELAST and CEM sweeps."""
    sweep = ([("elast", f"ELAST n_iter={10000}")]
             + [(f"elast[n_iter={n}]", f"ELAST n_iter={n}") for n in ELAST_SWEEP]
             + [("cem", "CEM I=10,H=50,K=1000")]
             + [(f"cem[I={i},H={h},K={k}]", f"CEM I={i},H={h},K={k}") for i, h, k in CEM_SWEEP])
    sweep = [s for s in sweep if (SWEEP_TASK, s[0]) in agg]
    if not sweep:
        return []
    lines = [f"## Success against planning time on {SWEEP_TASK} (appendix D.6)", "",
             "| setting | success (%) | planning time per query (s, mean) |", "|---|---|---|"]
    for name, label in sweep:
        e = agg[(SWEEP_TASK, name)]
        lines.append(f"| {label} | {fmt_success(e, n_seeds)} | "
                     f"{fmt_num(e, 'time_mean', '.3g')} |")
    return lines + [""]


def figure_lines(figures: dict[str, str] | None) -> list[str]:
    """The figures, captioned, with paths relative to RESULTS.md."""
    if not figures:
        return []
    lines = ["## Figures", ""]
    for cap, fig in figures.items():
        lines += [f"**{cap}**", "", f"![{cap}]({fig})", ""]
    return lines


def command_lines(agg: Agg) -> list[str]:
    """The `elast evaluate` command behind every row (training seed 0)."""
    lines = ["## Commands behind every row", "",
             "| task | method | command (per training seed) |", "|---|---|---|"]
    for (t, name), e in sorted(agg.items()):
        lines.append(f"| {t} | {name} | `{e['cmd']}` |")
    return lines + [""]


def results_md(store: GridStore, cells: list[Cell], *, cases: int = 100, chunk: int = 25,
               n_seeds: int = len(SEEDS), command: str = "elast report",
               figures: dict[str, str] | None = None) -> str:
    """RESULTS.md's text for ``cells`` from what ``store`` holds."""
    agg = aggregate(store, cells, cases, chunk)
    tasks = [t for t in TASKS if any(c.task == t for c in cells)]
    n_full = sum(len(e["seeds"]) for e in agg.values())
    lines = (intro(store, len(cells), n_full, cases, chunk, n_seeds, command)
             + method_tables(agg, tasks, n_seeds) + ablation_tables(agg, tasks, n_seeds)
             + sweep_table(agg, n_seeds) + figure_lines(figures) + command_lines(agg))
    return "\n".join(lines)


def write_results_md(path: Path, store: GridStore, cells: list[Cell], **kw) -> Path:
    """Write ``results_md`` (same keywords) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(results_md(store, cells, **kw))
    return path


def write_planner_arena(out_dir: Path, store: GridStore, cells: list[Cell], *,
                        cases: int = 100, chunk: int = 25) -> Path:
    """The stored grid as OMPL benchmark logs, one per task, and their Planner Arena
    database (``elast_cli.arena``): each method and ablation a planner, every stored case
    of every training seed a run."""
    from elast_cli.arena import write_arena
    tasks: dict[str, dict[str, tuple[dict, list[dict]]]] = {}
    for c in cells:
        rows, parts = store.cell_rows(c, cases, chunk)
        if not rows:
            continue
        label = METHOD_TITLES.get(c.method, c.method).replace(" ", "_") + (
            f"[{c.variant}]" if c.variant else "")
        _, seeded = tasks.setdefault(c.task, {}).setdefault(
            label, (parts[0].get("planner_cfg") or {}, []))
        seeded.extend({**r, "_seed": c.seed} for r in rows)
    return write_arena(out_dir, tasks, setup="elast report --planner-arena: one MPC episode "
                       "a run (time: its planning time; solved: its success)")
