"""The stored grid: one JSON file per finished chunk, and when a stored chunk is stale.

A chunk of cell ``c`` lives at ``<root>/<c.key>/cases_<first>-<last>.json`` and holds what
``elast_cli.planning.evaluate`` returned for it, plus the chunk's command line, the
checksums of the bundle and of its companion, the cell's four names and the host. A stored
chunk counts only while it would come out the same today: the same model and companion
(checksums), an iteration budget (no wall-clock cap), the planner configuration today's
defaults give (``expected_planner_cfg``) and the task's replan interval. Anything else
makes it stale: it is left on disk, reported as not run and run again.
"""

from __future__ import annotations

import dataclasses
import json
from functools import cache
from pathlib import Path

from elast_cli.common import bundle_sha, write_json
from elast_cli.planning import PlanSettings, planner_cfg
from elast_cli.report.grid import Cell, Chunk, chunks_of, companion_dir

__all__ = ["GridStore", "expected_planner_cfg", "recorded", "default_n_replan", "ADDED_LATER"]

#: planner settings added after chunks were stored, with the value those chunks ran with
#: (keyed by a field every config of that kind has): ELAST's and the stock planners'
#: ElastCfg, and CEM's
ADDED_LATER = {"p_sparse": {"action_sampler": "uniform", "proposal_uniform_fraction": 0.2,
                            "min_duration": 1, "max_duration": 1, "step_cost": 0.0,
                            "mpc_executor": "policy", "mpc_progress": None},
               "elite": {"action_sampler": "uniform"}}


class GridStore:
    """Finished chunks under ``root``; ``load`` gives a chunk's result while it is current."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def path(self, chunk: Chunk) -> Path:
        return self.root / chunk.cell.key / chunk.path_name

    def load(self, chunk: Chunk) -> dict | None:
        """The stored result of ``chunk``; None when there is none, it is unreadable or it
        is stale (``stale_because``)."""
        p = self.path(chunk)
        if not p.exists():
            return None
        try:
            d = json.loads(p.read_text())
        except ValueError:
            return None
        return None if stale_because(chunk.cell, d) else d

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


def stale_because(cell: Cell, d: dict) -> str | None:
    """Why a stored chunk ``d`` of ``cell`` no longer counts (None: it does). A field the
    chunk does not record (it was stored before the field was) is not held against it."""
    if d.get("time_limit_s") is not None:
        return "planned under a wall-clock cap: every cell is iteration-budgeted"
    sha = bundle_sha(cell.model)
    if sha is not None and d.get("model_sha256") not in (None, sha):
        return "the model was retrained"
    comp = companion_dir(cell)
    if comp is not None and d.get("companion_sha256") not in (None, bundle_sha(comp)):
        return "its baseline or proposal was retrained"
    if d.get("planner_cfg") is not None and recorded(d["planner_cfg"]) != recorded(
            expected_planner_cfg(cell)):
        return "the planner's defaults changed since"
    if d.get("n_replan") is not None and d["n_replan"] != default_n_replan(cell):
        return "the task's replan interval changed since"
    return None


def recorded(planner_cfg: dict) -> dict:
    """A chunk's planner_cfg in today's form: a model-based planner's chunk stored before
    the MPC loop recorded its execution feedback ran without it, and one stored before a
    setting existed ran with the value in ``ADDED_LATER``."""
    if not planner_cfg:
        return planner_cfg
    out = dict(planner_cfg)
    out.setdefault("mpc_feedback", None)
    for marker, added in ADDED_LATER.items():
        if marker in out:
            for k, v in added.items():
                out.setdefault(k, v)
    return out


def default_n_replan(cell: Cell) -> int:
    """The MPC replan interval a chunk of ``cell`` records (its task's default)."""
    from elast_ompl.planner.cfg import env_defaults
    return env_defaults(cell.env).n_replan


def expected_planner_cfg(cell: Cell) -> dict:
    """What a chunk of ``cell`` would record as ``planner_cfg`` with today's defaults (the
    same for every training seed: the bundle does not enter it)."""
    return _planner_cfg_of(dataclasses.replace(cell.settings, model=None))


@cache
def _planner_cfg_of(settings: PlanSettings) -> dict:
    return planner_cfg(settings)
