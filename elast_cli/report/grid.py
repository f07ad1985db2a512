"""The evaluation grid: its task rows, its methods and ablations, and its cells.

A ``Cell`` is one (task, method, variant, training seed); its ``settings`` are the
``elast_cli.planning.PlanSettings`` its chunks evaluate with, built once from those four
names, and a ``Chunk`` is a run of its test cases. The `elast evaluate` command line of a
chunk is derived from the settings (shown in RESULTS.md, stored with the chunk, and enough
to rerun it by hand); nothing reads a command line back.

To add a task row, add it to ``TASKS`` and ``TASK_GROUPS``; a method, to ``MAIN_METHODS``
and ``METHOD_TITLES`` (and its planner to ``elast_cli.planning.PLANNER_ALIASES``); an
ablation, to ``ABLATION_GRID`` and, when it is a planner setting rather than a model, to
``variant_settings``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from elast_cli.common import MODELS_DIR
from elast_cli.planning import COMPANION_OF, PlanSettings
from elast_ompl.planner import env_defaults
from training.paths import DATA_DIR
from training.paths import REPO_ROOT as REPO

__all__ = ["TASKS", "TASK_GROUPS", "MAIN_METHODS", "METHOD_TITLES", "ABLATION_GRID",
           "SAMPLER_VARIANTS", "MODEL_ABLATIONS", "SWEEP_TASK", "ELAST_SWEEP", "CEM_SWEEP",
           "SEEDS", "STOCK", "REPO", "DATA_DIR", "Cell", "Chunk", "build_grid", "chunks_of",
           "model_dir", "companion_dir", "repo_relative", "variant_settings"]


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
MAIN_METHODS = ("elast", "cem", "collocation", "gcbc", "visual_gcbc", "planet", "latco",
                "htm", "rrt", "est", "kpiece")
METHOD_TITLES = {"elast": "ELAST", "cem": "CPC-CEM", "collocation": "CPC-Collocation",
                 "gcbc": "CPC-GCBC", "visual_gcbc": "Visual GCBC", "planet": "PlaNet",
                 "latco": "LatCo", "htm": "HTM", "rrt": "OMPL RRT", "est": "OMPL EST",
                 "kpiece": "OMPL KPIECE1"}
#: ablation -> (tasks, title); D.1 on BlockS medium and hard, D.2-D.5 on the block tasks
#: the appendix shows them on (BlockS-hard, BlockAsym)
ABLATION_GRID: dict[str, tuple[tuple[str, ...], str]] = {
    "vae": (("BlockS-medium", "BlockS-hard"), "beta-VAE encoder (D.1)"),
    "vae_dyn": (("BlockS-medium", "BlockS-hard"), "beta-VAE + dynamics (D.1)"),
    "no_rejection": (("BlockS-hard", "BlockAsym"), "no transition rejection (D.2)"),
    "single_model": (("BlockS-hard", "BlockAsym"), "single dynamics model (D.3)"),
    "no_rewire": (("BlockS-hard", "BlockAsym"), "no rewiring (D.4)"),
    "no_sparse": (("BlockS-hard", "BlockAsym"), "p_sparse = 0 (D.5)"),
    # not ablations: D.10's future work, ELAST with the learned action proposal
    # (``--action-sampler learned``) on the block tasks, whose default is uniform (it must
    # not hurt there), and the paper's uniform actions on the tasks whose default is the
    # goal-conditioned proposal (chosen on validation cases, docs/PLANNER.md)
    "learned_actions": (("BlockS-hard", "BlockAsym", "BlockParam", "BlockParam8"),
                        "learned action proposal (ours)"),
    "uniform_actions": (("Button", "Drawer", "Hammer"), "uniform actions (the paper's)"),
}
#: grid variants that change only ELAST's action sampler (``ElastCfg.action_sampler``); a
#: variant never runs on a task whose default sampler it is (that is the main cell)
SAMPLER_VARIANTS = {"learned_actions": "learned", "uniform_actions": "uniform"}
#: variants that are models (trained with `elast train --encoder ...`), not planner settings
MODEL_ABLATIONS = ("vae", "vae_dyn")
#: D.6: success against planning time on BlockS-hard (the defaults are the main cells)
SWEEP_TASK = "BlockS-hard"
ELAST_SWEEP = (1000, 2500, 5000)
CEM_SWEEP = ((3, 25, 100), (5, 50, 300), (10, 50, 3000))
SEEDS = (0, 1, 2)
#: OMPL's stock planners get ELAST's budget in model steps: n_iter propagations a query (the
#: env's Table 3 n_iter) times the mean control duration (``problem.stock_budget``), no
#: wall-clock cap (a cap binds on a loaded machine and makes a cell depend on the load).
#: Chunks stored under a time limit are stale (``GridStore.load``).
STOCK = ("rrt", "est", "kpiece")


def model_dir(env: str, kind: str = "cpc", seed: int = 0) -> Path:
    """models/<Env>[_<kind>][_s<seed>]: seed 0 of the CPC model is the shipped default."""
    name = env + ("" if kind == "cpc" else f"_{kind}") + ("" if seed == 0 else f"_s{seed}")
    return MODELS_DIR / name


def repo_relative(p: Path) -> str:
    """``p`` relative to the repository (as command lines show bundles), else as given."""
    try:
        return str(Path(p).resolve().relative_to(REPO))
    except ValueError:
        return str(p)


def variant_settings(variant: str) -> dict:
    """The PlanSettings fields a grid variant sets: "n_iter=N" (the ELAST sweep),
    "I=..,H=..,K=.." (the CEM sweep, the elite keeping Table 7's 10 % of the candidates), a
    learned-sampler variant, or an ELAST ablation; {} for the defaults and the model
    ablations (those change the bundle, ``Cell.model``)."""
    if variant.startswith("n_iter="):
        return {"n_iter": int(variant.split("=")[1])}
    if variant.startswith("I="):
        i, h, k = (int(x.split("=")[1]) for x in variant.split(","))
        return {"cem_iterations": i, "cem_horizon": h, "cem_candidates": k,
                "cem_elite": max(k // 10, 1)}
    if variant in SAMPLER_VARIANTS:
        return {"action_sampler": SAMPLER_VARIANTS[variant]}
    if variant and variant not in MODEL_ABLATIONS:
        return {"ablation": variant}
    return {}


@dataclass(frozen=True, order=True)
class Cell:
    """One (task, method, variant, seed): ``variant`` is "" (defaults), an ablation name,
    "n_iter=N" (ELAST sweep) or "I=..,H=..,K=.." (CEM sweep); ``seed`` is the training seed
    (it picks the bundle; every seed's cell plans the same test cases)."""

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
        """Where the cell's chunks are stored under the grid's root."""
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
        """The companion model the cell needs beside its bundle: a baseline's own model
        (GCBC, visual GCBC, PlaNet: LatCo plans on PlaNet's; HTM), or the action proposal
        ("proposal") of an ELAST cell that plans with a learned sampler; None."""
        if self.method in COMPANION_OF:
            return COMPANION_OF[self.method]
        if self.method == "elast" and self.sampler != "uniform":
            return "proposal"
        return None

    @property
    def sampler(self) -> str | None:
        """ELAST's action sampler in this cell: its variant's, else the task's default
        (``PLANNER_DEFAULTS``); None for the other methods."""
        if self.method != "elast":
            return None
        return SAMPLER_VARIANTS.get(self.variant) or env_defaults(self.env).action_sampler

    @cached_property
    def settings(self) -> PlanSettings:
        """What the cell's chunks plan with: its task's environment and difficulty, its
        method, its bundle (as the repository-relative path a command line shows) and its
        variant's settings; planner seed 0 for every training seed."""
        return PlanSettings(self.env, difficulty=self.difficulty, planner=self.method,
                            model=repo_relative(self.model), **variant_settings(self.variant))

    @cached_property
    def planning_settings(self) -> PlanSettings:
        """``settings`` to plan with: the bundle's repository-relative path resolved against
        the repository's root (``training.paths.REPO_ROOT``), so a chunk or a figure's
        replay finds it from any working directory. ``settings`` keeps the relative form
        for the command line (``Chunk.argv``) and what a chunk stores."""
        model = self.settings.model
        return dataclasses.replace(self.settings, model=str(REPO / model) if model else None)

    def identity(self) -> dict:
        """The four names that make the cell, as its chunk files record them."""
        return {"task": self.task, "method": self.method, "variant": self.variant,
                "seed": self.seed}


@dataclass(frozen=True)
class Chunk:
    """Test cases ``first`` .. ``first + count - 1`` of ``cell``: one Ray task, one file."""

    cell: Cell
    first: int
    count: int

    @property
    def path_name(self) -> str:
        return f"cases_{self.first:03d}-{self.first + self.count - 1:03d}.json"

    @property
    def argv(self) -> list[str]:
        """The `elast evaluate` arguments of the chunk (after ``elast evaluate``)."""
        return self.cell.settings.argv() + ["--cases", str(self.count)] + (
            ["--first-case", str(self.first)] if self.first else [])

    @property
    def command(self) -> str:
        """The chunk's `elast evaluate` command line, derived from the cell's settings."""
        return "elast evaluate " + " ".join(self.argv)


def build_grid(tasks=None, methods=None, seeds=SEEDS, sweeps: bool = True) -> list[Cell]:
    """Every cell, in the order they should run: seed by seed, main methods first;
    ``tasks``, ``methods`` (method, ablation or cell names) and ``seeds`` select."""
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


def chunks_of(cell: Cell, cases: int, chunk: int) -> list[Chunk]:
    """The cell's ``cases`` test cases in chunks of ``chunk``."""
    return [Chunk(cell, f, min(chunk, cases - f)) for f in range(0, cases, chunk)]


def companion_dir(cell: Cell) -> Path | None:
    """Where the companion model ``cell.baseline`` lives beside the cell's bundle (None:
    the cell needs none)."""
    if cell.baseline is None:
        return None
    sub = ("proposal",) if cell.baseline == "proposal" else ("baselines", cell.baseline)
    return cell.model.joinpath(*sub)
