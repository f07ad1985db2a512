"""One latent planning query through ``ompl.tools.Benchmark``, with OMPL's log and the
SQLite database that ``ompl_benchmark_statistics`` builds (open it in Planner Arena).

Two columns are added to every run in the log, in OMPL's log convention (``name TYPE``):
``final latent distance to goal REAL`` and ``tree size INTEGER``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["run_benchmark", "add_run_columns"]

log = logging.getLogger(__name__)

EXTRA_COLUMNS = ("final latent distance to goal REAL", "tree size INTEGER")


def run_benchmark(model, z_start: np.ndarray, z_goal: np.ndarray, planners: list[str], *,
                  runs: int, out_dir: str | Path, env_id: str, time_limit: float | None = None,
                  n_iter: int | None = None, seed: int = 0, memory_mb: float = 4096.0,
                  variant: str | None = None, **planner_overrides) -> dict:
    """Benchmark ``planners`` on one latent query; returns a summary dict (per planner:
    solved fraction, median time, median goal distance, median tree size).

    The experiment is named ``<Env>_latent_query`` (OMPL's log parser keeps only a name's
    last word); the planner settings (ElastCfg and the budget) are experiment parameters;
    ``variant`` (an ablation's name) is appended to ELAST's planner name
    (``ELAST_no_rewire``), so Planner Arena tells the variants apart. `elast benchmark`'s
    OMPL console log is set to warnings here, and OMPL's progress goes to stderr, never to
    stdout."""
    from elast_ompl import ElastCfg, build_problem, quiet_ompl
    from envs import short_name

    short = short_name(env_id)
    cfg = ElastCfg.for_env(short, seed=seed, **planner_overrides)
    if n_iter is not None:
        cfg = cfg.replace(n_iter=n_iter)
    time_limit = float(time_limit) if time_limit is not None else 2.0
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log_path, db_path = out / "benchmark.log", out / "benchmark.db"
    quiet_ompl("warn")
    with build_problem(model, z_start, z_goal, cfg) as prob:
        extra, wall = _benchmark_runs(prob, model, cfg, planners, variant, f"{short}_latent_query",
                                      experiment_parameters(cfg, time_limit, seed),
                                      (time_limit, memory_mb, runs), log_path)
        goal_radius = prob.goal_radius
    add_run_columns(log_path, extra)
    _statistics(log_path, db_path)
    summary = {"env_id": env_id, "runs": runs, "time_limit_s": time_limit,
               "n_iter": cfg.n_iter, "wall_s": wall, "log": str(log_path), "db": str(db_path),
               "planners": {name: _planner_summary(recs, goal_radius)
                            for name, recs in extra.items()}}
    return summary


def _benchmark_runs(prob, model, cfg, planners: list[str], variant: str | None,
                    experiment: str, parameters: dict, request: tuple[float, float, int],
                    log_path: Path) -> tuple[dict[str, list[tuple[float, int]]], float]:
    """Run ``ompl.tools.Benchmark`` on the problem and save its log to ``log_path``:
    ({planner: [(final goal distance, tree size) per run]}, wall seconds). ``request``:
    (time limit, memory MB, runs)."""
    from ompl import tools as ot

    from elast_ompl import make_planner

    extra: dict[str, list[tuple[float, int]]] = {}
    bench = ot.Benchmark(prob.ss, experiment)
    for key, value in parameters.items():
        bench.addExperimentParameter(key, *value)
    made = []
    for name in planners:
        p = make_planner(name, prob.si, model, cfg, builtin_checker=prob.builtin_checker)
        if name == "elast" and variant:
            p.setName(f"ELAST_{variant}")
        made.append(p)
        bench.addPlanner(p)
    bench.setPostRunEvent(_run_recorder(prob, extra))
    time_limit, memory_mb, runs = request
    # time, memory, runs, progress update period, progress bar, save console, simplify
    req = ot.Request(time_limit, memory_mb, int(runs), 0.5, True, False, False)
    t0 = time.perf_counter()
    with _stdout_to_stderr():  # OMPL prints its progress bar on the C stdout
        bench.benchmark(req)
    wall = time.perf_counter() - t0
    bench.saveResultsToFile(str(log_path))
    bench.setPostRunEvent(lambda planner, run: None)
    del bench, made
    return extra, wall


def _run_recorder(prob, extra: dict[str, list[tuple[float, int]]]):
    """Benchmark's post-run event: append (final latent distance to goal, tree size) of
    the run to ``extra[planner name]`` (ELAST's from its result, a stock planner's from
    its planner data and the solution path)."""
    from ompl import base as ob

    from elast_ompl.spaces import path_to_arrays

    def post_run(planner, run) -> None:
        name = planner.getName()
        last = getattr(planner, "last_result", None)
        if last is not None:
            rec = (float(last.goal_distance), int(last.n_nodes))
        else:
            pd = ob.PlannerData(prob.si)
            planner.getPlannerData(pd)
            size = int(pd.numVertices())
            del pd
            dist = float(np.linalg.norm(prob.z_start - prob.z_goal))
            if prob.ss.haveSolutionPath():
                lat, _, _ = path_to_arrays(prob.ss.getSolutionPath(), prob.dim,
                                           prob.action_dim)
                dist = float(np.linalg.norm(lat[-1] - prob.z_goal))
            rec = (dist, size)
        extra.setdefault(name, []).append(rec)
    return post_run


def _planner_summary(recs: list[tuple[float, int]], goal_radius: float) -> dict:
    d = np.array([r[0] for r in recs])
    s = np.array([r[1] for r in recs])
    return {"runs": len(recs), "goal_distance_median": float(np.median(d)),
            "reached_fraction": float((d <= goal_radius + 1e-6).mean()),
            "tree_size_median": float(np.median(s))}


def experiment_parameters(cfg, time_limit: float, seed: int) -> dict[str, tuple[str, str]]:
    """The planner settings as OMPL experiment parameters: name -> (type, value)."""
    import dataclasses
    out = {"time_limit": ("REAL", f"{time_limit:g}"), "seed": ("INTEGER", str(seed))}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if v is None:
            continue
        kind = ("BOOLEAN" if isinstance(v, bool) else "INTEGER" if isinstance(v, int)
                else "REAL" if isinstance(v, float) else "VARCHAR(128)")
        out[f.name] = (kind, str(int(v)) if isinstance(v, bool) else str(v))
    return out


@contextlib.contextmanager
def _stdout_to_stderr():
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def add_run_columns(log_path: Path, extra: dict[str, list[tuple[float, int]]]) -> None:
    """Append EXTRA_COLUMNS to every run of every planner in an OMPL benchmark log."""
    lines = Path(log_path).read_text().splitlines()
    out, i, planner = [], 0, None
    while i < len(lines):
        line = lines[i]
        out.append(line)
        stripped = line.strip()
        if planner is None:
            for name in extra:  # section header: "ELAST", "control_RRT", ...
                if stripped == name or stripped.endswith("_" + name):
                    planner = name
        if planner is not None and stripped.endswith("properties for each run"):
            n = int(stripped.split()[0])
            out[-1] = f"{n + len(EXTRA_COLUMNS)} properties for each run"
            out.extend(lines[i + 1:i + 1 + n])
            out.extend(EXTRA_COLUMNS)
            i += n
            runs_line = lines[i + 1]
            out.append(runs_line)
            n_runs = int(runs_line.split()[0])
            recs = extra[planner]
            for r in range(n_runs):
                row = lines[i + 2 + r]
                dist, size = recs[r] if r < len(recs) else (float("nan"), 0)
                row = row.rstrip()
                row = row if not row or row.endswith(";") else row + ";"
                out.append(f"{row} {dist:.6g}; {size}; ")
            i += 1 + n_runs
            planner = None
        i += 1
    tmp = Path(log_path).with_suffix(".tmp")
    tmp.write_text("\n".join(out) + "\n")
    tmp.replace(log_path)


def _statistics(log_path: Path, db_path: Path) -> None:
    exe = shutil.which("ompl_benchmark_statistics") or str(
        Path(sys.executable).with_name("ompl_benchmark_statistics"))
    if db_path.exists():
        db_path.unlink()
    cmd = [exe, str(log_path), "-d", str(db_path)] if Path(exe).exists() else [
        sys.executable, "-m", "ompl.ompl_benchmark_statistics", str(log_path), "-d", str(db_path)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ompl_benchmark_statistics failed on {log_path}:\n{r.stderr[-2000:]}")
