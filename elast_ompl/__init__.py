"""ELAST (Expansive Latent Space Trees) as an OMPL planner, over any LatentModel.

Quick start (the shipped analytic fake model: a point mass with a wall)::

    import numpy as np
    from elast_ompl import ElastCfg, plan, plan_with, build_problem, run_episode, MPCCfg
    from elast_ompl import quiet_ompl
    from elast_ompl.testing import FakeLatentModel, PointMassEnv

    model = FakeLatentModel()                          # any LatentModel (protocols.py)
    z_start, z_goal = model.embed(np.array([[-0.6, -0.6], [0.6, -0.6]]))

    result = plan(model, z_start, z_goal, ElastCfg(n_iter=5000))   # pure numpy
    print(result.summary())          # elast: exact, 21 states, cost 2.481, ...
    result.latents, result.actions, result.edge_kinds             # (L, D), (L-1, A), (L-1,)

    # the same query through OMPL, beside the stock planners (same goal, same rejection);
    # OMPL logs from "debug" until a program says otherwise, and the stock planners draw
    # from OMPL's process-wide generator: reseed_ompl seeds it from the cfg's seed
    quiet_ompl("warn")
    for name in ("elast", "rrt", "est", "kpiece1"):
        res = plan_with(name, model, z_start, z_goal, ElastCfg(n_iter=5000), reseed_ompl=True)
        print(res.summary())

    with build_problem(model, z_start, z_goal, ElastCfg(), planner="elast") as prob:
        prob.ss                      # the oc.SimpleSetup, e.g. for ompl.tools.Benchmark
        res = prob.solve(time_limit=1.0)
    # closed: no OMPL object outlives the block (no nanobind leak warnings at exit)

    env = PointMassEnv(start=(-0.6, -0.6), goal=(0.6, -0.6))
    episode = run_episode(env, model, env.goal_image(), MPCCfg(n_max=80))
    print(episode.success, episode.steps)

Per-environment defaults (appendix Table 3) live in ``PLANNER_DEFAULTS``;
``ElastCfg.for_env("BlockS")`` and ``MPCCfg.for_env("BlockS")`` use them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

# Names load on first use (PEP 562), so the numpy core (``plan``, ``ElastCfg``, ``testing``)
# imports without touching ompl; the OMPL adapters load when first asked for.
_EXPORTS = {
    "LatentModel": "elast_ompl.protocols", "Calibration": "elast_ompl.protocols",
    "calibrate": "elast_ompl.protocols",
    "ElastCfg": "elast_ompl.planner.cfg", "PLANNER_DEFAULTS": "elast_ompl.planner.cfg",
    "env_defaults": "elast_ompl.planner.cfg",
    "plan": "elast_ompl.planner.search", "ElastSearch": "elast_ompl.planner.search",
    "PlanResult": "elast_ompl.planner.result", "PlanStatus": "elast_ompl.planner.result",
    "EdgeKind": "elast_ompl.planner.tree", "TreeSnapshot": "elast_ompl.planner.tree",
    "ModelOutputError": "elast_ompl.planner.transitions",
    "ActionProposal": "elast_ompl.planner.actions",
    "ELAST": "elast_ompl.planner.elast",
    "LatentProblem": "elast_ompl.problem", "build_problem": "elast_ompl.problem",
    "make_planner": "elast_ompl.problem", "plan_with": "elast_ompl.problem",
    "PLANNER_NAMES": "elast_ompl.problem", "quiet_ompl": "elast_ompl.problem",
    "seed_ompl": "elast_ompl.problem",
    "MPCCfg": "elast_ompl.mpc", "EpisodeResult": "elast_ompl.mpc",
    "run_episode": "elast_ompl.mpc", "Controller": "elast_ompl.mpc",
    "Episode": "elast_ompl.mpc", "TreeController": "elast_ompl.mpc",
    "SequenceController": "elast_ompl.mpc",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'elast_ompl' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # for type checkers and IDEs: the same names, eagerly
    # ruff: noqa: F401
    from elast_ompl.mpc import (
        Controller,
        Episode,
        EpisodeResult,
        MPCCfg,
        SequenceController,
        TreeController,
        run_episode,
    )
    from elast_ompl.planner.actions import ActionProposal
    from elast_ompl.planner.cfg import PLANNER_DEFAULTS, ElastCfg, env_defaults
    from elast_ompl.planner.elast import ELAST
    from elast_ompl.planner.result import PlanResult, PlanStatus
    from elast_ompl.planner.search import ElastSearch, plan
    from elast_ompl.planner.transitions import ModelOutputError
    from elast_ompl.planner.tree import EdgeKind, TreeSnapshot
    from elast_ompl.problem import (
        PLANNER_NAMES,
        LatentProblem,
        build_problem,
        make_planner,
        plan_with,
        quiet_ompl,
        seed_ompl,
    )
    from elast_ompl.protocols import Calibration, LatentModel, calibrate
