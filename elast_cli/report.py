"""`elast report`: the evaluation grid (environment x method x seed) on Ray, and RESULTS.md.

The grid (``build_grid``) is the paper's protocol on the block environments: every method
and ablation on its tasks, 3 training seeds, 100 test cases per cell. A cell is split into
chunks of cases; every chunk is one Ray task whose result comes back to the driver and is
stored as ``<results>/<task>/<method>/s<seed>/cases_<first>-<last>.json``. A stored chunk
whose model checksum still matches is never rerun, so an interrupted grid resumes where it
stopped. Missing datasets and model bundles are made first, by the same code as
``elast collect`` / ``elast train`` / ``elast train-baseline`` (resumable too), as Ray tasks
that the chunks depend on.

Ray: a local instance by default (``--cpus`` workers); ``--address`` joins a cluster
instead, and nothing else changes. On a cluster every node needs this repository at the
same path with ``data/`` and ``models/`` on a shared filesystem (bundles are written where
they are trained); results travel back to the driver through Ray.

After the grid (or with ``--write-only`` from whatever is stored) the driver writes
docs/RESULTS.md: success mean +- std over seeds, steps to success and planning time per
query for every method and ablation on every task, marking cells not run; ``--figures``
adds the pictures of appendix D.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from elast_cli.common import MODELS_DIR, bundle_sha, write_json

__all__ = ["Cell", "Chunk", "build_grid", "GridStore", "run_grid", "write_results_md",
           "add_parser", "TASKS", "MAIN_METHODS"]

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
DATA_DIR = Path(os.environ.get("ELAST_DATA", REPO / "data"))

#: task -> (environment, difficulty)
TASKS: dict[str, tuple[str, str | None]] = {
    "BlockS-medium": ("BlockS", "medium"), "BlockS-hard": ("BlockS", "hard"),
    "BlockAsym": ("BlockAsym", None), "BlockParam": ("BlockParam", None),
    "BlockParam8": ("BlockParam8", None),
    "PlanarArm": ("PlanarArm", None), "Reach": ("Reach", None), "Button": ("Button", None),
    "Drawer": ("Drawer", None), "Hammer": ("Hammer", None), "Cable": ("Cable", None),
    "CableParam": ("CableParam", None),
}
#: RESULTS.md's tables, one per group of task columns
TASK_GROUPS: dict[str, tuple[str, ...]] = {
    "block tasks": ("BlockS-medium", "BlockS-hard", "BlockAsym", "BlockParam", "BlockParam8"),
    "arm, Metaworld and cable tasks": ("PlanarArm", "Reach", "Button", "Drawer", "Hammer",
                                       "Cable", "CableParam"),
}
MAIN_METHODS = ("elast", "cem", "collocation", "gcbc", "visual_gcbc", "rrt", "est", "kpiece")
METHOD_TITLES = {"elast": "ELAST", "cem": "CPC-CEM", "collocation": "CPC-Collocation",
                 "gcbc": "CPC-GCBC", "visual_gcbc": "Visual GCBC", "rrt": "OMPL RRT",
                 "est": "OMPL EST", "kpiece": "OMPL KPIECE1"}
#: ablation -> (tasks, title); D.1 on BlockS medium and hard, D.2-D.5 on the block tasks
#: the appendix shows them on (BlockS-hard, BlockAsym)
ABLATION_GRID: dict[str, tuple[tuple[str, ...], str]] = {
    "vae": (("BlockS-medium", "BlockS-hard"), "beta-VAE encoder (D.1)"),
    "vae_dyn": (("BlockS-medium", "BlockS-hard"), "beta-VAE + dynamics (D.1)"),
    "no_rejection": (("BlockS-hard", "BlockAsym"), "no transition rejection (D.2)"),
    "single_model": (("BlockS-hard", "BlockAsym"), "single dynamics model (D.3)"),
    "no_rewire": (("BlockS-hard", "BlockAsym"), "no rewiring (D.4)"),
    "no_sparse": (("BlockS-hard", "BlockAsym"), "p_sparse = 0 (D.5)"),
    # not an ablation: D.10's future work, ELAST with the learned action proposal
    # (``--action-sampler learned``), on the tasks where uniform actions fall short and on
    # the block tasks, where it must not hurt
    "learned_actions": (("BlockS-hard", "BlockAsym", "BlockParam", "BlockParam8", "Button",
                         "Drawer", "Hammer"), "learned action proposals (ours)"),
}
#: tasks whose ELAST row falls short, and why (measured, docs/MODELS.md); RESULTS.md says it
SHORTFALLS: dict[str, str] = {
    "PlanarArm": "below the 80 % it should reach; its latent resolves the arm's small "
                 "steps poorly (one-step error 0.34 d_avg, with ten times the quick budget "
                 "for the dynamics and the policy) and the executor stalls (docs/MODELS.md, "
                 "\"The arm tasks\"). Seeds 1 and 2 are not trained yet.",
    "Button": "its seed-0 model (tracking hand) solves 3 of 20 validation cases with held "
              "expansions and the plan executor, 1 of 20 with the paper's settings; its test "
              "cells are not run. Its latent ranks states poorly (Spearman 0.39 against the "
              "state distance, one-step error 0.55 d_avg) even with the hand tracking its "
              "target; a longer encoder is the next measurement (docs/MODELS.md, \"Button "
              "and Drawer\").",
    "Drawer": "45 +- 4 % over three seeds with held expansions, a step cost, the goal "
              "proposal and the plan executor (its defaults, set on validation cases: 14 of "
              "20, against 0 of 20 with the paper's settings); its failures run out of Table "
              "6's steps short of the closed drawer (the episodes figure shows one). Its latent "
              "ranks states poorly (Spearman 0.18 against the state distance, one-step error "
              "0.45 d_avg), as Button's does (docs/MODELS.md, \"Button and Drawer\").",
    "Cable": "its seed-0 model does not plan yet: 1 of 20 validation cases, every plan "
             "approximate; ten times the heads' budget and a CPC horizon of 3 do not help "
             "(docs/MODELS.md, \"The Metaworld and cable tasks\"). Its test cells are run "
             "once a model plans.",
}
#: grid variants that plan with the bundle's learned action proposal
SAMPLER_VARIANTS = {"learned_actions": "learned"}
MODEL_ABLATIONS = ("vae", "vae_dyn")
#: D.6: success against planning time on BlockS-hard (the defaults are the main cells)
SWEEP_TASK = "BlockS-hard"
ELAST_SWEEP = (1000, 2500, 5000)
CEM_SWEEP = ((3, 25, 100), (5, 50, 300), (10, 50, 3000))
SEEDS = (0, 1, 2)
#: OMPL's stock planners get ELAST's budget in model steps: n_iter propagations a query (the
#: env's Table 3 n_iter) times the mean control duration (``problem.stock_budget``), no
#: wall-clock cap (a cap binds on a loaded machine and makes a cell depend on
#: the load: BlockAsym RRT seed 0 was 29 % under a 1 s cap against 97 and 100 % on the
#: other seeds). Chunks stored under a time limit are stale (``GridStore.load``).
STOCK = ("rrt", "est", "kpiece")


def model_dir(env: str, kind: str = "cpc", seed: int = 0) -> Path:
    """models/<Env>[_<kind>][_s<seed>]: seed 0 of the CPC model is the shipped default."""
    name = env + ("" if kind == "cpc" else f"_{kind}") + ("" if seed == 0 else f"_s{seed}")
    return MODELS_DIR / name


def _rel(p: Path) -> str:
    try:
        return str(Path(p).resolve().relative_to(REPO))
    except ValueError:
        return str(p)


@dataclass(frozen=True, order=True)
class Cell:
    """One (task, method, variant, seed): ``variant`` is "" (defaults), an ablation name,
    "n_iter=N" (ELAST sweep) or "I=..,H=..,K=.." (CEM sweep)."""

    task: str
    method: str
    variant: str = ""
    seed: int = 0

    @property
    def env(self) -> str:
        return TASKS[self.task][0]

    @property
    def difficulty(self) -> str | None:
        return TASKS[self.task][1]

    @property
    def name(self) -> str:
        return self.method + (f"[{self.variant}]" if self.variant else "")

    @property
    def key(self) -> str:
        v = self.variant.replace("=", "").replace(",", "_")
        return f"{self.task}/{self.method}{'-' + v if v else ''}/s{self.seed}"

    @property
    def model_kind(self) -> str:
        return self.variant if self.variant in MODEL_ABLATIONS else "cpc"

    @property
    def model(self) -> Path:
        return model_dir(self.env, self.model_kind, self.seed)

    @property
    def baseline(self) -> str | None:
        """The companion model the cell needs beside its bundle: a GCBC baseline, or the
        action proposal ("proposal") of a learned-sampler variant; None."""
        if self.method in ("gcbc", "visual_gcbc"):
            return self.method
        return "proposal" if self.variant in SAMPLER_VARIANTS else None

    def evaluate_args(self) -> list[str]:
        """The `elast evaluate` arguments of this cell (without --cases)."""
        a = [self.env]
        if self.difficulty:
            a += ["--difficulty", self.difficulty]
        a += ["--planner", self.method, "--model", _rel(self.model)]
        v = self.variant
        if v.startswith("n_iter="):
            a += ["--n-iter", v.split("=")[1]]
        elif v.startswith("I="):
            i, h, k = (int(x.split("=")[1]) for x in v.split(","))
            # the elite keeps Table 7's 10 % of the candidates
            a += ["--cem-iterations", str(i), "--cem-horizon", str(h),
                  "--cem-candidates", str(k), "--cem-elite", str(max(k // 10, 1))]
        elif v in SAMPLER_VARIANTS:
            a += ["--action-sampler", SAMPLER_VARIANTS[v]]
        elif v and v not in MODEL_ABLATIONS:
            a += ["--ablation", v]
        return a


@dataclass(frozen=True)
class Chunk:
    cell: Cell
    first: int
    count: int

    @property
    def path_name(self) -> str:
        return f"cases_{self.first:03d}-{self.first + self.count - 1:03d}.json"

    @property
    def command(self) -> str:
        args = self.cell.evaluate_args() + ["--cases", str(self.count)]
        if self.first:
            args += ["--first-case", str(self.first)]
        return "elast evaluate " + " ".join(args)


def build_grid(tasks=None, methods=None, seeds=SEEDS, sweeps: bool = True) -> list[Cell]:
    """Every cell, in the order they should run: seed by seed, main methods first."""
    tasks = list(tasks or TASKS)
    want = set(methods) if methods else None

    def keep(c: Cell) -> bool:
        tag = c.variant if c.variant in ABLATION_GRID else c.method
        return c.task in tasks and (want is None or tag in want or c.name in want)

    out: list[Cell] = []
    for s in seeds:
        for t in TASKS:
            out += [Cell(t, m, "", s) for m in MAIN_METHODS]
        for ab, (ts, _) in ABLATION_GRID.items():
            out += [Cell(t, "elast", ab, s) for t in ts]
        if sweeps:
            out += [Cell(SWEEP_TASK, "elast", f"n_iter={n}", s) for n in ELAST_SWEEP]
            out += [Cell(SWEEP_TASK, "cem", f"I={i},H={h},K={k}", s) for i, h, k in CEM_SWEEP]
    return [c for c in out if keep(c)]


# --- the store ---------------------------------------------------------------------
class GridStore:
    """Finished chunks under ``root``; a chunk is valid while its model's checksum holds."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def path(self, chunk: Chunk) -> Path:
        return self.root / chunk.cell.key / chunk.path_name

    def load(self, chunk: Chunk) -> dict | None:
        p = self.path(chunk)
        if not p.exists():
            return None
        try:
            d = json.loads(p.read_text())
        except ValueError:
            return None
        if d.get("time_limit_s") is not None:
            return None  # planned under a wall-clock cap: every cell is iteration-budgeted
        sha = bundle_sha(chunk.cell.model)
        if sha is not None and d.get("model_sha256") not in (None, sha):
            return None  # the model was retrained: stale
        comp = companion_dir(chunk.cell)
        if comp is not None and d.get("companion_sha256") not in (None, bundle_sha(comp)):
            return None  # its baseline or proposal was retrained: stale
        if d.get("planner_cfg") is not None and _recorded(d["planner_cfg"]) != _recorded(
                expected_planner_cfg(chunk.cell)):
            return None  # the planner's defaults changed since: stale
        if d.get("n_replan") is not None and d["n_replan"] != _default_n_replan(chunk.cell):
            return None  # the task's replan interval changed since: stale
        return d

    def save(self, chunk: Chunk, result: dict) -> None:
        write_json(self.path(chunk), result)

    def cell_rows(self, cell: Cell, cases: int, chunk: int) -> tuple[list[dict], list[dict]]:
        """(case rows, chunk dicts) of the stored chunks of ``cell``."""
        rows, parts = [], []
        for ch in chunks_of(cell, cases, chunk):
            d = self.load(ch)
            if d is not None:
                rows += d["cases"]
                parts.append(d)
        return rows, parts


_EXPECTED: dict[Cell, dict] = {}


#: planner settings added after chunks were stored, with the value those chunks ran with
#: (keyed by a field every config of that kind has): ELAST's and the stock planners'
#: ElastCfg, and CEM's
_ADDED_LATER = {"p_sparse": {"action_sampler": "uniform", "proposal_uniform_fraction": 0.2,
                             "min_duration": 1, "max_duration": 1, "step_cost": 0.0,
                             "mpc_executor": "policy"},
                "elite": {"action_sampler": "uniform"}}


def _recorded(planner_cfg: dict) -> dict:
    """A chunk's planner_cfg in today's form: a model-based planner's chunk stored before
    the MPC loop recorded its execution feedback ran without it, and one stored before a
    setting existed ran with the value in ``_ADDED_LATER``."""
    if not planner_cfg:
        return planner_cfg
    out = dict(planner_cfg)
    out.setdefault("mpc_feedback", None)
    for marker, added in _ADDED_LATER.items():
        if marker in out:
            for k, v in added.items():
                out.setdefault(k, v)
    return out


def _default_n_replan(cell: Cell) -> int:
    """The MPC replan interval a chunk of ``cell`` records (its task's default)."""
    from elast_ompl.planner.cfg import env_defaults
    return env_defaults(cell.env).n_replan


def expected_planner_cfg(cell: Cell) -> dict:
    """What a chunk of ``cell`` would record as ``planner_cfg`` with today's defaults."""
    key = dataclasses.replace(cell, seed=0)
    if key not in _EXPECTED:
        from elast_cli.main import build_parser
        from elast_cli.planning import planner_cfg_from_args
        args = build_parser().parse_args(Chunk(key, 0, 1).command.split()[1:])
        _EXPECTED[key] = planner_cfg_from_args(args)
    return _EXPECTED[key]


def chunks_of(cell: Cell, cases: int, chunk: int) -> list[Chunk]:
    return [Chunk(cell, f, min(chunk, cases - f)) for f in range(0, cases, chunk)]


# --- Ray tasks ---------------------------------------------------------------------
def _cli(argv: list[str]) -> str:
    from elast_cli.main import main
    rc = main(argv)
    if rc:
        raise RuntimeError(f"elast {' '.join(argv)} failed with status {rc} (its error line "
                           "is above)")
    return " ".join(argv)


def _task_dataset(env: str) -> str:
    return _cli(["collect", env, "--out", str(DATA_DIR / env), "--quiet"])


def _task_train(env: str, kind: str, seed: int, threads: int, _dep=None) -> str:
    out = model_dir(env, kind, seed)
    if bundle_sha(out):
        return str(out)
    args = ["train", env, "--data", str(DATA_DIR / env), "--out", str(out), "--seed",
            str(seed), "--threads", str(threads), "--quiet"]
    if kind != "cpc":
        args += ["--encoder", kind]
    return _cli(args)


def _task_baseline(env: str, seed: int, kind: str, threads: int, _dep=None) -> str:
    out = model_dir(env, "cpc", seed)
    if kind == "proposal":
        return _cli(["train-proposal", env, "--data", str(DATA_DIR / env), "--model",
                     str(out), "--seed", str(seed), "--threads", str(threads), "--quiet"])
    return _cli(["train-baseline", env, "--data", str(DATA_DIR / env), "--model", str(out),
                 "--kind", kind, "--seed", str(seed), "--threads", str(threads), "--quiet"])


def _task_chunk(chunk: Chunk, *_deps) -> dict:
    from elast_cli.main import build_parser
    from elast_cli.planning import evaluate_from_args
    args = build_parser().parse_args(chunk.command.split()[1:] + ["--quiet"])
    res = evaluate_from_args(args)
    res["command"] = chunk.command
    res["model_sha256"] = bundle_sha(chunk.cell.model)
    comp = companion_dir(chunk.cell)
    if comp is not None:
        res["companion_sha256"] = bundle_sha(comp)
    res["cell"] = dataclasses.asdict(chunk.cell)
    res["host"] = os.uname().nodename
    return res


def companion_dir(cell: Cell) -> Path | None:
    """Where the companion model ``cell.baseline`` lives beside the cell's bundle (None:
    the cell needs none)."""
    if cell.baseline is None:
        return None
    sub = ("proposal",) if cell.baseline == "proposal" else ("baselines", cell.baseline)
    return cell.model.joinpath(*sub)


def _baseline_done(cell: Cell) -> bool:
    return (companion_dir(cell) / "config.json").exists()


def run_grid(cells: list[Cell], store: GridStore, *, cases: int = 100, chunk: int = 25,
             address: str | None = None, cpus: int | None = None, train_threads: int = 1,
             progress=print, dry_run: bool = False) -> dict:
    """Run every missing chunk of ``cells`` (making missing datasets and models first)."""
    todo = [ch for c in cells for ch in chunks_of(c, cases, chunk) if store.load(ch) is None]
    bundles = sorted({(c.env, c.model_kind, c.seed) for c in cells
                      if any(ch.cell == c for ch in todo)})
    need_train = [b for b in bundles if not bundle_sha(model_dir(*b))]
    need_base = sorted({(c.env, c.seed, c.baseline) for c in cells if c.baseline
                        and any(ch.cell == c for ch in todo) and not _baseline_done(c)})
    need_data = sorted({b[0] for b in need_train} | {b[0] for b in need_base})
    summary = {"chunks_todo": len(todo), "chunks_stored": sum(
        len(chunks_of(c, cases, chunk)) for c in cells) - len(todo),
        "train": [str(model_dir(*b)) for b in need_train],
        "baselines": [f"{model_dir(e, 'cpc', s)}:{k}" for e, s, k in need_base],
        "datasets": need_data}
    progress(f"grid: {len(cells)} cells, {summary['chunks_stored']} chunks stored, "
             f"{len(todo)} to run; train {len(need_train)} models, {len(need_base)} "
             f"baselines; collect {len(need_data)} datasets")
    if dry_run or not todo:
        return summary
    import ray
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False,
                  configure_logging=True)
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=cpus or os.cpu_count(), **kw)
    env_vars = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    opts = dict(num_cpus=1, runtime_env={"env_vars": env_vars}, max_retries=0)
    r_data = ray.remote(_task_dataset).options(**opts)
    r_train = ray.remote(_task_train).options(**(opts | {"num_cpus": train_threads}))
    r_base = ray.remote(_task_baseline).options(**(opts | {"num_cpus": train_threads}))
    r_chunk = ray.remote(_task_chunk).options(**opts)
    data_ref = {e: r_data.remote(e) for e in need_data}
    train_ref = {b: r_train.remote(*b, train_threads, data_ref.get(b[0])) for b in need_train}
    base_ref = {(e, s, k): r_base.remote(e, s, k, train_threads,
                                         train_ref.get((e, "cpc", s)) or data_ref.get(e))
                for e, s, k in need_base}
    pending = {}
    for ch in todo:
        c = ch.cell
        deps = [r for r in (train_ref.get((c.env, c.model_kind, c.seed)),
                            base_ref.get((c.env, c.seed, c.baseline))) if r is not None]
        pending[r_chunk.remote(ch, *deps)] = ch
    done, failed = 0, []
    t0 = time.perf_counter()

    def _stop(signum, frame):  # SIGTERM behaves like Ctrl-C: stop, keep what is stored
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _stop)
    try:
        while pending:
            # a short timeout keeps the driver responsive to Ctrl-C / SIGTERM
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            if not ready:
                continue
            ch = pending.pop(ready[0])
            try:
                res = ray.get(ready[0])
            except Exception as e:  # a failed chunk is reported, the grid goes on
                failed.append((ch.cell.key, str(e).splitlines()[-1][:300]))
                progress(f"FAILED {ch.cell.key} {ch.path_name}: {failed[-1][1]}")
                continue
            store.save(ch, res)
            done += 1
            progress(f"[{done}/{len(todo)} {time.perf_counter() - t0:.0f} s] {ch.cell.key} "
                     f"{ch.path_name}: success {res['success_rate']:.2f}")
    except KeyboardInterrupt:
        progress(f"interrupted: {done} chunks stored in this run, {len(pending)} not finished;"
                 " rerun the same command to resume")
        summary["interrupted"] = True
    finally:
        signal.signal(signal.SIGTERM, old)
        if pending:
            # no ray.cancel: Ray 2.61 can abort when a task's reply races a cancel.
            # Disconnecting stops them: tasks whose owner (this driver) is gone are killed,
            # and a local instance shuts down with it
            ray.shutdown()
    summary |= {"chunks_done": done, "failed": failed}
    return summary


# --- RESULTS.md --------------------------------------------------------------------
def _cell_stats(rows: list[dict]) -> dict:
    succ = [r["success"] for r in rows]
    steps = [r["steps"] for r in rows if r["success"]]
    times = [t for r in rows for t in r["planning_times"]]
    return {"n": len(rows), "success": float(np.mean(succ)) if succ else math.nan,
            "steps": float(np.mean(steps)) if steps else math.nan,
            "time_median": float(np.median(times)) if times else math.nan,
            "time_mean": float(np.mean(times)) if times else math.nan}


def aggregate(store: GridStore, cells: list[Cell], cases: int, chunk: int) -> dict:
    """(task, name) -> {"seeds": {seed: stats}, "complete": [...], "commands": [...]}."""
    out: dict[tuple[str, str], dict] = {}
    for c in cells:
        rows, parts = store.cell_rows(c, cases, chunk)
        e = out.setdefault((c.task, c.name), {
            "seeds": {}, "partial": {},
            "cmd": Chunk(dataclasses.replace(c, seed=0), 0, cases).command})
        if len(rows) == cases:
            e["seeds"][c.seed] = _cell_stats(rows)
        elif rows:
            e["partial"][c.seed] = len(rows)
    return out


def _fmt_success(e: dict | None, n_seeds: int) -> str:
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


def _fmt_num(e: dict | None, key: str, fmt: str) -> str:
    if e is None or not e["seeds"]:
        return "-"
    v = [s[key] for s in e["seeds"].values() if not math.isnan(s[key])]
    return format(float(np.mean(v)), fmt) if v else "-"


def write_results_md(path: Path, store: GridStore, cells: list[Cell], *, cases: int = 100,
                     chunk: int = 25, n_seeds: int = len(SEEDS), command: str = "elast report",
                     figures: dict[str, str] | None = None) -> Path:
    agg = aggregate(store, cells, cases, chunk)
    tasks = [t for t in TASKS if any(c.task == t for c in cells)]
    n_full = sum(len(e["seeds"]) for e in agg.values())
    lines = [
        "# Results: ELAST against its baselines and ablations",
        "",
        f"Generated by `{command}` (elast_cli/report.py) from the stored grid in "
        f"`{_rel(store.root)}`; rerun it to resume or refresh. Protocol (issue 5, appendix "
        f"B/C/D): {cases} test cases per cell (the same cases for every method: case i is "
        "`sample_task(default_rng(i))`), success by the simulator's true state within the "
        "Table 6 step limit, models trained with the **quick** profile (docs/MODELS.md), "
        f"{n_seeds} training seeds per environment (a seed is a separately trained bundle: "
        "`models/<Env>` is seed 0, `models/<Env>_s1`, `models/<Env>_s2`). Success is the mean "
        "+- standard deviation over seeds of the per-seed success rate, in percent. A cell "
        "with fewer seeds says which; a cell not run is marked so and never estimated.",
        "",
        f"Filled: {n_full} (cell, seed) results of {len(cells)}.",
        "",
        "Each row's number comes from the `elast evaluate` command listed under the tables "
        "(shown for training seed 0; seeds 1 and 2 use the `_s1`, `_s2` bundles; `elast "
        f"report` runs it in chunks of {chunk} cases with `--first-case`). Every method has a "
        "deterministic budget, recorded in each chunk: ELAST n_iter candidate expansions a "
        "query (Table 3's, per environment; `n_iter` in the chunk), OMPL's stock planners "
        "the same model steps: n_iter propagations of the same model, times the mean "
        "control duration where a task holds its expansions for several steps (no "
        "wall-clock cap), CEM and "
        "collocation their Table 7 iterations x candidates, the goal-conditioned policies "
        "one forward pass a step. "
        "Planning times are wall-clock seconds on the machine that ran the chunk (each chunk "
        "records its host), one thread per task; on a shared machine they carry its load, so "
        "compare them within a table rather than with other runs.",
        "",
        "BlockParam, BlockParam8 and PlanarArm, whose obstacles change from episode to "
        "episode, run "
        "with the MPC loop's execution feedback on, their default (`--feedback`, "
        "docs/PLANNER.md): for every method that plans on the model (ELAST, CEM, "
        "collocation, the stock planners) a step that fell far short of the prediction "
        "blocks that transition for the rest of the episode; the goal-conditioned policies "
        "have no model to correct. The other tasks run the paper's loop (feedback off); "
        "BlockParam's paper's-loop cells are kept in results/paper_loop (docs/BASELINES.md). "
        "BlockParam8's models also read the context image's window around the block "
        "(`context_glimpse`, docs/MODELS.md \"BlockParam8\").",
        "",
        "Every default chosen by looking at outcomes (budgets, tolerances, feedback, training "
        "overrides) was chosen, or checked again, on validation cases (case seeds 1000 and "
        "above), never on these test cases: docs/PLANNER.md, \"Defaults checked on "
        "validation cases\". The arm, Metaworld and cable rows use the same protocol; a cell "
        "marked not run has no stored result yet.",
        "",
        *[f"**{task}**: {note}" + "\n" for task, note in SHORTFALLS.items()],
    ]

    def table(title: str, names: list[tuple[str, str]], fmt, cols=None) -> None:
        cols = cols or tasks
        lines.extend([f"## {title}", "", "| method | " + " | ".join(cols) + " |",
                      "|---|" + "---|" * len(cols)])
        for name, label in names:
            cells_txt = [fmt(agg.get((t, name))) if (t, name) in agg else "n/a" for t in cols]
            lines.append(f"| {label} | " + " | ".join(cells_txt) + " |")
        lines.append("")

    mains = [(m, METHOD_TITLES[m]) for m in MAIN_METHODS if any(n == m for _, n in agg)]
    for group, group_tasks in TASK_GROUPS.items():
        cols = [t for t in group_tasks if t in tasks]
        if not cols:
            continue
        table(f"Success rate (%), {group}", mains, lambda e: _fmt_success(e, n_seeds), cols)
        table(f"Steps to success (mean over successful episodes and seeds), {group}", mains,
              lambda e: _fmt_num(e, "steps", ".1f"), cols)
        table(f"Planning time per query (s, median over queries; mean over seeds), {group}",
              mains, lambda e: _fmt_num(e, "time_median", ".3g"), cols)
    ablations = {a: v for a, v in ABLATION_GRID.items() if a not in SAMPLER_VARIANTS}
    abl = [("elast", "ELAST")] + [(f"elast[{a}]", t) for a, (_, t) in ablations.items()
                                  if any(n == f"elast[{a}]" for _, n in agg)]
    abl_tasks = [t for t in tasks if any(t in ts for ts, _ in ablations.values())]
    table("Ablations of ELAST: success rate (%)", abl, lambda e: _fmt_success(e, n_seeds),
          abl_tasks)
    table("Ablations of ELAST: steps to success", abl, lambda e: _fmt_num(e, "steps", ".1f"),
          abl_tasks)
    for v in SAMPLER_VARIANTS:
        v_tasks = [t for t in tasks if t in ABLATION_GRID[v][0]]
        rows = [("elast", "ELAST (uniform actions)"), (f"elast[{v}]", ABLATION_GRID[v][1])]
        if v_tasks and any(n == f"elast[{v}]" for _, n in agg):
            table("Learned action proposals: success rate (%)", rows,
                  lambda e: _fmt_success(e, n_seeds), v_tasks)
            table("Learned action proposals: steps to success", rows,
                  lambda e: _fmt_num(e, "steps", ".1f"), v_tasks)
    sweep = ([("elast", f"ELAST n_iter={10000}")]
             + [(f"elast[n_iter={n}]", f"ELAST n_iter={n}") for n in ELAST_SWEEP]
             + [("cem", "CEM I=10,H=50,K=1000")]
             + [(f"cem[I={i},H={h},K={k}]", f"CEM I={i},H={h},K={k}") for i, h, k in CEM_SWEEP])
    sweep = [s for s in sweep if (SWEEP_TASK, s[0]) in agg]
    if sweep:
        lines += [f"## Success against planning time on {SWEEP_TASK} (appendix D.6)", "",
                  "| setting | success (%) | planning time per query (s, mean) |", "|---|---|---|"]
        for name, label in sweep:
            e = agg[(SWEEP_TASK, name)]
            lines.append(f"| {label} | {_fmt_success(e, n_seeds)} | "
                         f"{_fmt_num(e, 'time_mean', '.3g')} |")
        lines.append("")
    if figures:
        lines += ["## Figures", ""]
        for cap, fig in figures.items():
            lines += [f"**{cap}**", "", f"![{cap}]({fig})", ""]
    lines += ["## Commands behind every row", "",
              "| task | method | command (per training seed) |", "|---|---|---|"]
    for (t, name), e in sorted(agg.items()):
        lines.append(f"| {t} | {name} | `{e['cmd']}` |")
    lines.append("")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


# --- figures -----------------------------------------------------------------------
def _held_out(env: str, episodes: int = 200):
    """A small fresh dataset (seed 10000, as `elast diagnose`), cached under runs/."""
    import envs
    out = REPO / "runs" / "heldout" / env
    envs.collect(env, out, episodes=episodes, seed=10_000, progress=False)
    return envs.load_dataset(out, env)


def _pick_cases(store: GridStore, cell: Cell, cases: int, chunk: int, success: bool,
                n: int) -> list[int]:
    rows, _ = store.cell_rows(cell, cases, chunk)
    return [r["case"] for r in rows if bool(r["success"]) == success][:n]


def make_report_figures(store: GridStore, img_dir: Path, *, cases: int = 100,
                        chunk: int = 25, progress=print,
                        tasks: list[str] | None = None) -> dict[str, str]:
    """The appendix D figures from the stored grid and the seed-0 models; returns
    {caption: path relative to docs/}. A figure whose inputs are missing is skipped;
    ``tasks`` draws only the figures of those tasks (None: all)."""
    import envs
    from elast_cli import report_figures as rf
    from elast_cli.main import build_parser
    from elast_cli.planning import replay_cases, single_thread
    from training import load_bundle
    single_thread()
    img_dir = Path(img_dir)
    img_dir.mkdir(parents=True, exist_ok=True)
    figs: dict[str, str] = {}

    def rel(p: Path) -> str:
        return os.path.relpath(p, img_dir.parent)

    def wanted(*names: str) -> bool:
        return tasks is None or any(t in tasks for t in names)

    # D.6: success against planning time
    cells = build_grid(tasks=[SWEEP_TASK], methods=["elast", "cem"]) if wanted(SWEEP_TASK) else []
    agg = aggregate(store, cells, cases, chunk)
    series: dict[str, list[dict]] = {"ELAST": [], "CEM": []}
    for (t, name), e in agg.items():
        if t != SWEEP_TASK or not e["seeds"]:
            continue
        succ = np.array([v["success"] for v in e["seeds"].values()])
        tm = float(np.mean([v["time_mean"] for v in e["seeds"].values()]))
        if name == "elast" or name.startswith("elast[n_iter"):
            label = "n_iter=" + (name.split("=")[1].rstrip("]") if "[" in name else "10000")
            series["ELAST"].append({"label": label, "time_s": tm,
                                    "success_mean": succ.mean(), "success_std": succ.std()})
        elif name == "cem" or name.startswith("cem[I="):
            label = name[4:-1] if "[" in name else "I=10,H=50,K=1000"
            series["CEM"].append({"label": label, "time_s": tm,
                                  "success_mean": succ.mean(), "success_std": succ.std()})
    if any(series.values()):
        for v in series.values():
            v.sort(key=lambda d: d["time_s"])
        p = rf.success_vs_time_figure(img_dir / "success_vs_time.png",
                                      {k: v for k, v in series.items() if v},
                                      title=f"{SWEEP_TASK}: success against planning time")
        figs["Success against planning time per query, BlockS-hard (D.6)"] = rel(p)
        progress(f"figure {p}")

    if wanted("BlockS-hard", "BlockS-medium"):
        env = envs.make("BlockS")
        try:
            ds = _held_out("BlockS")
            models = {label: load_bundle(model_dir("BlockS", kind, 0)) for kind, label in
                      (("cpc", "CPC"), ("vae", "beta-VAE"), ("vae_dyn", "beta-VAE + dynamics"))
                      if bundle_sha(model_dir("BlockS", kind, 0))}
            if models:
                p = rf.latent_spaces_figure(img_dir / "latent_spaces.png", models, ds, env)
                figs["Latent spaces of the BlockS models, Isomap (D.1)"] = rel(p)
                progress(f"figure {p}")
            # D.9/D.10: successful and failed ELAST episodes, rerun from their stored cases
            cpc = models.get("CPC")
            ref = rf.encode_reference(cpc, ds) if cpc is not None else None
            for task_name in ("BlockS-hard", "BlockS-medium"):
                cell = Cell(task_name, "elast", "", 0)
                for ok, tag in ((True, "successful"), (False, "failed")):
                    picked = _pick_cases(store, cell, cases, chunk, ok, 3)
                    if not picked or cpc is None:
                        continue
                    args = build_parser().parse_args(Chunk(cell, 0, 1).command.split()[1:])
                    eps = replay_cases(args, picked)
                    p = rf.paths_figure(img_dir / f"paths_{task_name}_{tag}.png", env, cpc, eps,
                                        title=f"ELAST on {task_name}: {tag} episodes "
                                              f"(cases {picked})", reference=ref)
                    figs[f"{tag.capitalize()} ELAST episodes on {task_name} (D.9/D.10)"] = rel(p)
                    progress(f"figure {p}")
        finally:
            env.close()
    # D.10 on the other tasks: failed ELAST episodes (no plan overlay: the reference latents
    # would have to be encoded in each case's own context)
    for task_name in ("BlockAsym", "BlockParam", "BlockParam8"):
        if not wanted(task_name):
            continue
        cell = Cell(task_name, "elast", "", 0)
        picked = _pick_cases(store, cell, cases, chunk, False, 3)
        if not picked or not bundle_sha(cell.model):
            continue
        args = build_parser().parse_args(Chunk(cell, 0, 1).command.split()[1:])
        eps = replay_cases(args, picked)
        env = envs.make(cell.env)
        try:
            p = rf.paths_figure(img_dir / f"paths_{task_name}_failed.png", env,
                                load_bundle(cell.model), eps,
                                title=f"ELAST on {task_name}: failed episodes (cases {picked})")
        finally:
            env.close()
        figs[f"Failed ELAST episodes on {task_name} (D.10)"] = rel(p)
        progress(f"figure {p}")
    # the other tasks: a successful and a failed ELAST episode (frames) and each first
    # plan's tree, images and latents only (their states are joint angles, hand and object
    # positions, cable shapes: no one top-down workspace to draw them on)
    for task_name in TASK_GROUPS["arm, Metaworld and cable tasks"]:
        cell = Cell(task_name, "elast", "", 0)
        if not wanted(task_name) or not bundle_sha(cell.model):
            continue
        picked = [(tag, c) for ok, tag in ((True, "successful"), (False, "failed"))
                  for c in _pick_cases(store, cell, cases, chunk, ok, 1)]
        if not picked:
            continue
        args = build_parser().parse_args(Chunk(cell, 0, 1).command.split()[1:])
        eps = replay_cases(args, [c for _, c in picked], keep_observations=True)
        rows = [(f"case {c}", task, ep) for (_, c), (task, ep) in zip(picked, eps)]
        p = rf.episodes_figure(img_dir / f"episodes_{task_name}.png", rows,
                               title=f"ELAST on {task_name}, seed-0 model")
        figs[f"ELAST episodes on {task_name}: frames and the first plan's tree"] = rel(p)
        progress(f"figure {p}")
    # D.5: trees for several p_sparse, on BlockAsym as in Fig. 18 (BlockS-hard otherwise)
    for name, diff in (("BlockAsym", None), ("BlockS", "hard")):
        if not wanted("BlockAsym", "BlockS-hard") or not bundle_sha(model_dir(name)):
            continue
        env = envs.make(name)
        try:
            task = env.unwrapped.sample_task(np.random.default_rng(0), diff)
            m = load_bundle(model_dir(name))
            ref = rf.encode_reference(m, _held_out(name))
            from elast_ompl import ElastCfg
            p = rf.tree_figure(img_dir / f"trees_{name}.png", m, env, task,
                               n_iter=ElastCfg.for_env(name).n_iter, reference=ref)
            figs[f"ELAST trees on {name} for p_sparse 0, 0.39, 0.78 (D.5)"] = rel(p)
            progress(f"figure {p}")
        finally:
            env.close()
        break
    return figs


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
        cfg, seeded = tasks.setdefault(c.task, {}).setdefault(
            label, (parts[0].get("planner_cfg") or {}, []))
        seeded.extend({**r, "_seed": c.seed} for r in rows)
    return write_arena(out_dir, tasks, setup="elast report --planner-arena: one MPC episode "
                       "a run (time: its planning time; solved: its success)")


# --- the command -------------------------------------------------------------------
FIGURE_INDEX = "report_figures.json"  # {caption: path relative to docs/}, beside the images


def _drawn_figures(index: Path) -> dict | None:
    """The captions and pictures of the last `--figures` run (RESULTS.md keeps listing
    them when a later run only refreshes the tables), without any picture since deleted."""
    try:
        figs = json.loads(index.read_text())
    except (OSError, ValueError):
        return None
    root = index.parent.parent
    return {cap: p for cap, p in figs.items() if (root / p).exists()} or None


def _selection(args) -> tuple[list[str] | None, list[str] | None, list[int]]:
    """--tasks, --methods and --seeds as lists; a name that is not in the grid is refused
    (a typo would otherwise run, and report, less than asked)."""
    from elast_cli.common import UsageError

    def names(text: str | None) -> list[str] | None:
        return [t.strip() for t in text.split(",") if t.strip()] if text else None

    tasks, methods = names(args.tasks), names(args.methods)
    bad = [t for t in tasks or [] if t not in TASKS]
    if bad:
        raise UsageError(f"--tasks {','.join(bad)}: not in the grid; tasks are {list(TASKS)}")
    known = set(MAIN_METHODS) | set(ABLATION_GRID) | {c.name for c in build_grid()}
    bad = [m for m in methods or [] if m not in known]
    if bad:
        raise UsageError(f"--methods {','.join(bad)}: not in the grid; methods are "
                         f"{list(MAIN_METHODS)}, ablations {list(ABLATION_GRID)}")
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        raise UsageError(f"--seeds {args.seeds!r}: a comma list of training seeds, e.g. "
                         "0,1,2") from None
    bad = [s for s in seeds if s not in SEEDS]
    if bad or not seeds:
        raise UsageError(f"--seeds {args.seeds!r}: the grid's training seeds are "
                         f"{list(SEEDS)}")
    return tasks, methods, seeds


def cmd_report(args) -> None:
    from elast_cli.common import UsageError
    tasks, methods, seeds = _selection(args)
    cells = build_grid(tasks=tasks, methods=methods, seeds=seeds, sweeps=not args.no_sweeps)
    if not cells:
        raise UsageError("--tasks/--methods/--seeds select no cell; tasks are "
                         f"{list(TASKS)}, methods {list(MAIN_METHODS) + list(ABLATION_GRID)}")
    store = GridStore(Path(args.results))
    command = "elast " + " ".join(sys.argv[1:]) if sys.argv[1:] else "elast report"
    summary: dict = {}
    if not args.write_only:
        summary = run_grid(cells, store, cases=args.cases, chunk=args.chunk,
                           address=args.address, cpus=args.cpus,
                           train_threads=args.train_threads, dry_run=args.dry_run)
        if args.dry_run:
            print(json.dumps(summary, indent=1))
            return
    img_dir = Path(args.out).parent / "img"
    index = img_dir / FIGURE_INDEX
    if args.figures:
        fig_tasks = tasks
        figs = make_report_figures(store, img_dir, cases=args.cases, chunk=args.chunk,
                                   tasks=fig_tasks)
        if fig_tasks is not None:  # the other tasks' figures of earlier runs stay listed
            figs = {**(_drawn_figures(index) or {}), **figs}
        img_dir.mkdir(parents=True, exist_ok=True)
        tmp = index.with_suffix(".tmp")
        tmp.write_text(json.dumps(figs, indent=1))
        tmp.replace(index)
    else:  # the figures drawn last, while their pictures are still there
        figs = _drawn_figures(index)
    # RESULTS.md always describes the whole grid from what is stored, whatever part of it
    # this run was told to run (--tasks/--methods/--seeds only choose what runs)
    filtered = args.tasks or args.methods or args.no_sweeps or args.seeds != ",".join(
        map(str, SEEDS))
    if filtered:
        command = "elast report --write-only" + (" --figures" if args.figures else "")
    out = write_results_md(Path(args.out), store, build_grid(), cases=args.cases,
                           chunk=args.chunk, command=command, figures=figs)
    print(f"wrote {out}")
    if args.planner_arena:
        db = write_planner_arena(Path(args.planner_arena), store, build_grid(),
                                 cases=args.cases, chunk=args.chunk)
        print(f"wrote {db} (open it in Planner Arena)")
    if summary.get("interrupted"):
        raise SystemExit(130)


def add_parser(sub) -> None:
    r = sub.add_parser("report", help="the evaluation grid on Ray -> docs/RESULTS.md",
                       description=__doc__,
                       formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    r.add_argument("--address", default=None,
                   help="Ray cluster address (default: start a local Ray instance)")
    r.add_argument("--cpus", type=int, default=None, help="local Ray workers (default: all)")
    r.add_argument("--results", default=str(REPO / "results" / "grid"),
                   help="where finished chunks are stored")
    r.add_argument("--out", default=str(REPO / "docs" / "RESULTS.md"))
    r.add_argument("--tasks", default=None, help=f"comma list of {list(TASKS)}")
    r.add_argument("--methods", default=None,
                   help="comma list of methods and ablations (default: all)")
    r.add_argument("--seeds", default="0,1,2", help="training seeds to run")
    r.add_argument("--cases", type=int, default=100)
    r.add_argument("--chunk", type=int, default=25, help="cases per Ray task")
    r.add_argument("--train-threads", type=int, default=1,
                   help="CPUs (torch threads) per training task")
    r.add_argument("--no-sweeps", action="store_true", help="skip the D.6 sweeps")
    r.add_argument("--figures", action="store_true",
                   help="also draw the appendix D figures (with --tasks: only those tasks' "
                        "figures; the others drawn before stay listed)")
    r.add_argument("--write-only", action="store_true",
                   help="only rewrite RESULTS.md from what is stored")
    r.add_argument("--dry-run", action="store_true", help="say what would run, run nothing")
    r.add_argument("--planner-arena", metavar="DIR", default=None,
                   help="also write the stored grid as OMPL benchmark logs and DIR/grid.db "
                        "for Planner Arena, every method a planner")
    r.set_defaults(func=cmd_report)
