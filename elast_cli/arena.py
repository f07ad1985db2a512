"""The evaluation grid as OMPL benchmark logs and a Planner Arena database.

`elast report --planner-arena DIR` writes one OMPL benchmark log per task
(``DIR/<task>.log``: the experiment is the task, each method or ablation a planner, each
test case of each training seed a run) and turns them into ``DIR/grid.db`` with OMPL's own
``ompl_benchmark_statistics``, so every method of the grid, the baselines included, can be
compared in Planner Arena (plannerarena.org, or ``ompl_planner_arena`` locally).

A run is one MPC episode, not one query: ``time`` is its total planning time, ``solved``
its success, and the episode's steps, final distance to the goal, number of plans and of
approximate plans, training seed and case index are properties of their own. The planner's
settings (the chunk's recorded planner config) are its common properties.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path

__all__ = ["write_arena", "RUN_PROPERTIES"]

#: (OMPL property name with its type, how a stored case row gives it)
RUN_PROPERTIES = (
    ("time REAL", lambda r: sum(r["planning_times"])),
    ("solved BOOLEAN", lambda r: int(bool(r["success"]))),
    ("steps INTEGER", lambda r: int(r["steps"])),
    ("final distance REAL", lambda r: float(r["final_distance"])),
    ("plans INTEGER", lambda r: len(r["planning_times"])),
    ("approximate plans INTEGER", lambda r: int(r["n_approximate"])),
    ("training seed INTEGER", lambda r: int(r["_seed"])),
    ("test case INTEGER", lambda r: int(r["case"])),  # ("case" is an SQL keyword)
)


def _value(v) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _settings(planner_cfg: dict) -> list[str]:
    flat = []
    for k, v in sorted(planner_cfg.items()):
        if isinstance(v, dict):
            flat += [f"{k}.{kk} = {vv}" for kk, vv in sorted(v.items())]
        else:
            flat.append(f"{k} = {v}")
    return flat


def task_log(task: str, planners: dict[str, tuple[dict, list[dict]]], setup: str) -> str:
    """The OMPL benchmark log of one task: planners maps a planner name to (its recorded
    planner config, its case rows, each with ``_seed``)."""
    n_runs = max((len(rows) for _, rows in planners.values()), default=0)
    lines = [
        "elast-ompl version 0.1.0",
        f"Experiment {task}",  # one word: OMPL's parser keeps the last word of the line
        "0 experiment properties",
        f"Running on {platform.node() or 'host'}",
        f"Starting at {time.strftime('%Y-%m-%d %H:%M:%S')}",
        "<<<|", setup, "|>>>",
        "<<<|", "stored grid results (docs/RESULTS.md)", "|>>>",
        "0 is the random seed",
        "0 seconds per run",
        "0 MB per run",
        f"{n_runs} runs per planner",
        "0 seconds spent to collect the data",
        "0 enum types",
        f"{len(planners)} planners",
    ]
    for name, (cfg, rows) in planners.items():
        settings = _settings(cfg)
        lines += [name, f"{len(settings)} common properties", *settings,
                  f"{len(RUN_PROPERTIES)} properties for each run",
                  *[p for p, _ in RUN_PROPERTIES], f"{len(rows)} runs"]
        lines += ["".join(f"{_value(get(r))}; " for _, get in RUN_PROPERTIES) for r in rows]
        lines.append(".")
    return "\n".join(lines) + "\n"


def write_arena(out_dir: str | Path, tasks: dict[str, dict[str, tuple[dict, list[dict]]]],
                setup: str = "") -> Path:
    """Write ``<task>.log`` for every task and build ``grid.db`` from them with OMPL's
    log parser; returns the database's path."""
    from ompl._benchmark_statistics import readBenchmarkLog
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    logs = []
    for task, planners in tasks.items():
        if not planners:
            continue
        p = out / f"{task}.log"
        p.write_text(task_log(task, planners, setup or f"elast report: {task}"))
        logs.append(str(p))
    db = out / "grid.db"
    tmp = out / "grid.db.tmp"
    tmp.unlink(missing_ok=True)
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):  # the parser prints every planner
        readBenchmarkLog(str(tmp), logs, False)
    os.replace(tmp, db)
    (out / "index.json").write_text(json.dumps({"logs": [Path(x).name for x in logs],
                                                "db": db.name}, indent=1))
    return db
