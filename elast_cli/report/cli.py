"""`elast report`: the evaluation grid (environment x method x seed) on Ray, and RESULTS.md.

The grid is the paper's protocol on the block environments and the arm, Metaworld and cable
tasks: every method and ablation on its tasks, 3 training seeds, 100 test cases per cell. A
cell is split into chunks of cases; every chunk is one Ray task whose result comes back to
the driver and is stored as ``<results>/<task>/<method>/s<seed>/cases_<first>-<last>.json``.
A stored chunk that is still current (the same model, planner configuration and replan
interval) is never rerun, so an interrupted grid resumes where it stopped. Missing datasets
and model bundles are made first, by ``elast collect`` / ``elast train`` / ``elast
train-baseline`` (resumable too), as Ray tasks that the chunks depend on.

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

import argparse
import json
import sys
from pathlib import Path

from elast_cli.common import UsageError
from elast_cli.report.grid import ABLATION_GRID, MAIN_METHODS, SEEDS, TASKS, build_grid
from elast_cli.report.store import GridStore
from training.paths import DOCS_DIR, RESULTS_DIR

__all__ = ["add_parser", "cmd_report", "selection"]


def selection(args) -> tuple[list[str] | None, list[str] | None, list[int]]:
    """--tasks, --methods and --seeds as lists; a name that is not in the grid is refused
    (a typo would otherwise run, and report, less than asked)."""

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


def figures_for(args, tasks: list[str] | None, store: GridStore) -> dict | None:
    """The figures RESULTS.md lists: drawn now with --figures (with --tasks only those
    tasks', the others' from earlier runs kept listed), else those drawn last, while their
    pictures are still there."""
    from elast_cli.report.figure_set import (
        FIGURE_INDEX,
        drawn_figures,
        make_report_figures,
        write_figure_index,
    )
    img_dir = Path(args.out).parent / "img"
    index = img_dir / FIGURE_INDEX
    if not args.figures:
        return drawn_figures(index)
    figs = make_report_figures(store, img_dir, cases=args.cases, chunk=args.chunk, tasks=tasks)
    if tasks is not None:
        figs = {**(drawn_figures(index) or {}), **figs}
    write_figure_index(index, figs)
    return figs


def cmd_report(args) -> None:
    from elast_cli.report.runner import run_grid
    from elast_cli.report.tables import write_planner_arena, write_results_md
    tasks, methods, seeds = selection(args)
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
    figs = figures_for(args, tasks, store)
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
    """Add `elast report` to the `elast` command's subparsers."""
    r = sub.add_parser("report", help="the evaluation grid on Ray -> docs/RESULTS.md",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--address", default=None,
                   help="Ray cluster address (default: start a local Ray instance)")
    r.add_argument("--cpus", type=int, default=None, help="local Ray workers (default: all)")
    r.add_argument("--results", default=str(RESULTS_DIR / "grid"),
                   help="where finished chunks are stored")
    r.add_argument("--out", default=str(DOCS_DIR / "RESULTS.md"))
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
