"""ELAST's planner core: config, tree, node selection, rewiring, the numpy search.

Everything here except ``elast.py`` (the ``ob.Planner``) is OMPL-free batched numpy.
"""

from elast_ompl.planner.cfg import PLANNER_DEFAULTS, ElastCfg, EnvDefaults, env_defaults
from elast_ompl.planner.result import PlanResult, PlanStatus
from elast_ompl.planner.search import ElastSearch, plan
from elast_ompl.planner.transitions import ModelOutputError
from elast_ompl.planner.tree import EdgeKind, Tree, TreeSnapshot

__all__ = [
           "PLANNER_DEFAULTS",
           "EdgeKind",
           "ElastCfg",
           "ElastSearch",
           "EnvDefaults",
           "ModelOutputError",
           "PlanResult",
           "PlanStatus",
           "Tree",
           "TreeSnapshot",
           "env_defaults",
           "plan",
]
