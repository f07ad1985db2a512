"""`elast report`: the evaluation grid, its stored results, RESULTS.md and the figures.

The package, module by module:

- ``grid``: the task rows, methods, ablations and sweeps; ``Cell`` (one task, method,
  variant and training seed, with the ``PlanSettings`` it evaluates) and ``Chunk``
- ``store``: the chunk files under results/grid and when one is stale
- ``runner``: running the missing chunks (and making their datasets and models) on Ray
- ``tables``: RESULTS.md's Markdown, and the Planner Arena export
- ``figure_set``: which appendix D figures are drawn from the stored grid, and their index
- ``figures``: the drawing functions of those figures
- ``cli``: the `elast report` argument parser and command

The names below are the ones other modules and the tests use.
"""

from elast_cli.report.cli import add_parser, cmd_report
from elast_cli.report.figure_set import FIGURE_INDEX, make_report_figures
from elast_cli.report.grid import (
    ABLATION_GRID,
    MAIN_METHODS,
    METHOD_TITLES,
    SEEDS,
    TASK_GROUPS,
    TASKS,
    Cell,
    Chunk,
    build_grid,
    chunks_of,
    companion_dir,
    model_dir,
)
from elast_cli.report.runner import run_grid
from elast_cli.report.store import GridStore, expected_planner_cfg
from elast_cli.report.tables import aggregate, write_planner_arena, write_results_md

__all__ = ["ABLATION_GRID", "FIGURE_INDEX", "MAIN_METHODS", "METHOD_TITLES", "SEEDS",
           "TASKS", "TASK_GROUPS", "Cell", "Chunk", "GridStore", "add_parser", "aggregate",
           "build_grid", "chunks_of", "cmd_report", "companion_dir", "expected_planner_cfg",
           "make_report_figures", "model_dir", "run_grid", "write_planner_arena",
           "write_results_md"]
