"""The evaluation grid's bookkeeping (no Ray, no simulator): cells, commands, the store,
RESULTS.md."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from elast_cli import report
from elast_cli.main import build_parser
from elast_cli.report import Cell, Chunk, GridStore, build_grid, chunks_of, write_results_md

ROOT = Path(__file__).resolve().parents[2]


def test_grid_covers_the_protocol():
    cells = build_grid()
    keys = {c.key for c in cells}
    assert len(keys) == len(cells)  # no duplicates
    for t in report.TASKS:
        for m in report.MAIN_METHODS:
            for s in report.SEEDS:
                assert Cell(t, m, "", s).key in keys
    # D.1 on BlockS only, D.2-D.5 on BlockS-hard and BlockAsym
    assert Cell("BlockS-medium", "elast", "vae", 0).key in keys
    assert Cell("BlockAsym", "elast", "vae", 0).key not in keys
    assert Cell("BlockAsym", "elast", "no_rewire", 2).key in keys
    # seed 0 of everything runs before seed 1
    assert max(i for i, c in enumerate(cells) if c.seed == 0) < min(
        i for i, c in enumerate(cells) if c.seed == 1)


def test_grid_filters():
    cells = build_grid(tasks=["BlockS-hard"], methods=["elast", "no_sparse"], seeds=[1],
                       sweeps=False)
    assert {c.name for c in cells} == {"elast", "elast[no_sparse]"}
    assert all(c.seed == 1 and c.task == "BlockS-hard" for c in cells)


@pytest.mark.parametrize("cell", [
    Cell("BlockS-hard", "elast", "", 0), Cell("BlockS-hard", "rrt", "", 1),
    Cell("BlockS-hard", "elast", "no_rejection", 2), Cell("BlockS-medium", "elast", "vae", 1),
    Cell("BlockS-hard", "elast", "n_iter=2500", 0),
    Cell("BlockS-hard", "cem", "I=3,H=25,K=100", 0), Cell("BlockParam", "gcbc", "", 2)])
def test_chunk_commands_parse_as_elast_evaluate(cell):
    ch = Chunk(cell, 25, 25)
    args = build_parser().parse_args(ch.command.split()[1:])
    assert args.cmd == "evaluate" and args.first_case == 25 and args.cases == 25
    assert args.planner == cell.method
    assert args.model.endswith(cell.model.name)
    if cell.variant == "no_rejection":
        assert args.ablation == "no_rejection"
    if cell.variant.startswith("n_iter"):
        assert args.n_iter == 2500
    if cell.variant.startswith("I="):
        assert (args.cem_iterations, args.cem_horizon, args.cem_candidates) == (3, 25, 100)
    # every method is iteration-budgeted: no wall-clock cap that a loaded machine binds
    assert args.time_limit is None


def test_a_cells_command_line_gives_back_its_settings():
    """Every cell's chunk command is derived from its settings; parsed as `elast evaluate`
    it means the same settings (so a command shown in RESULTS.md reruns the chunk)."""
    from elast_cli.planning import PlanSettings
    for cell in build_grid():
        for ch in chunks_of(cell, 100, 25):
            args = build_parser().parse_args(["evaluate", *ch.argv])
            assert PlanSettings.from_args(args) == cell.settings, ch.command
            assert (args.cases, args.first_case) == (ch.count, ch.first)
    # every flag the settings can carry survives the trip, not only the grid's
    s = PlanSettings("BlockS", difficulty="easy", planner="rrt", model="models/BlockS_s1",
                     seed=3, n_iter=1200, time_limit=1.5, tau_t=3, tau_e=95,
                     edge_replay_tol="none", action_sampler="learned_goal",
                     proposal_uniform_fraction=0.25, control_duration=(2, 4), step_cost=0.5,
                     executor="plan", n_replan=7, feedback="on", shortcut=2)
    assert PlanSettings.from_args(build_parser().parse_args(["evaluate", *s.argv()])) == s
    s = PlanSettings("PlanarArm", executor="progress", progress_window=5, progress_tube=0.75)
    assert PlanSettings.from_args(build_parser().parse_args(["evaluate", *s.argv()])) == s
    c = PlanSettings("BlockS", planner="cem", cem_iterations=3, cem_horizon=25,
                     cem_candidates=100, cem_elite=10, control_duration=(3, 3))
    assert PlanSettings.from_args(build_parser().parse_args(["plan", *c.argv(), "--out",
                                                             "x"])) == c


#: stored chunks of the committed grid, one per kind of planner configuration
STORED = [("BlockS-hard", "elast", "", 0), ("BlockS-hard", "cem", "", 1),
          ("BlockS-medium", "collocation", "", 2), ("Drawer", "rrt", "", 0),
          ("BlockParam8", "elast", "", 0),
          ("BlockParam", "gcbc", "", 0), ("BlockAsym", "elast", "no_rewire", 1),
          ("BlockS-hard", "elast", "n_iter=2500", 0), ("BlockS-hard", "cem", "I=3,H=25,K=100", 2),
          ("BlockS-medium", "elast", "vae", 0), ("Drawer", "elast", "", 0),
          ("PlanarArm", "elast", "", 0)]


@pytest.mark.parametrize("names", STORED, ids=["/".join(map(str, n)) for n in STORED])
def test_a_stored_chunk_of_the_grid_still_loads_as_current(tmp_path, monkeypatch, names):
    """A chunk file as results/grid holds it loads unchanged and is current for its cell
    (the same path, and no staleness check trips on it), given a bundle of the checksum it
    recorded."""
    import shutil
    cell = Cell(*names)
    ch = chunks_of(cell, 100, 25)[0]
    stored = report.GridStore(ROOT / "results" / "grid").path(ch)
    if not stored.exists():
        pytest.skip(f"{stored} is not in this checkout")
    d = json.loads(stored.read_text())
    assert d["command"] == ch.command and d["cell"] == cell.identity()
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    cell = Cell(*names)  # its bundle under the patched models directory
    for where, key in ((cell.model, "model_sha256"),
                       (report.companion_dir(cell), "companion_sha256")):
        if where is not None and d.get(key):
            where.mkdir(parents=True, exist_ok=True)
            (where / "config.json").write_text(json.dumps({"weights_sha256": d[key]}))
    store = GridStore(tmp_path / "grid")
    store.path(ch).parent.mkdir(parents=True)
    shutil.copy(stored, store.path(ch))
    assert store.load(ch) == d


def test_model_paths():
    assert Cell("BlockS-hard", "elast", "", 0).model.name == "BlockS"
    assert Cell("BlockS-hard", "elast", "", 2).model.name == "BlockS_s2"
    assert Cell("BlockS-hard", "elast", "vae_dyn", 1).model.name == "BlockS_vae_dyn_s1"


def _fake_bundle_loader(monkeypatch) -> list[Path]:
    """``training.load_bundle`` replaced by one that only reads the bundle's config.json
    (FileNotFoundError where it is not there); the list of the bundles it loaded."""
    import training
    loaded: list[Path] = []

    def load_bundle(path, env_id=None):
        json.loads((Path(path) / "config.json").read_text())
        loaded.append(Path(path))
        return object()

    monkeypatch.setattr(training, "load_bundle", load_bundle, raising=False)
    monkeypatch.setattr(training, "BundleError", type("BundleError", (Exception,), {}),
                        raising=False)
    return loaded


def test_a_cells_planning_finds_its_bundle_from_any_directory(tmp_path, monkeypatch):
    """A cell's bundle is repository-relative in its settings (command line, stored chunks)
    and resolved against the repository's root to plan with, whatever the working
    directory; a relative --model of a user's own command line stays relative to theirs."""
    import dataclasses

    from elast_cli.planning import PlanSettings, build_planning
    repo, elsewhere, user = tmp_path / "repo", tmp_path / "elsewhere", tmp_path / "user"
    monkeypatch.setattr(report.grid, "REPO", repo)
    monkeypatch.setattr(report.grid, "MODELS_DIR", repo / "models")
    for root in (repo, user):
        (root / "models" / "BlockS").mkdir(parents=True)
        (root / "models" / "BlockS" / "config.json").write_text("{}")
    elsewhere.mkdir()
    loaded = _fake_bundle_loader(monkeypatch)
    cell = Cell("BlockS-hard", "elast", "", 0)
    assert cell.settings.model == "models/BlockS"
    assert "--model models/BlockS " in chunks_of(cell, 25, 25)[0].command + " "
    assert cell.planning_settings == dataclasses.replace(
        cell.settings, model=str(repo / "models" / "BlockS"))
    monkeypatch.chdir(elsewhere)
    run = build_planning(cell.planning_settings)
    assert loaded == [repo / "models" / "BlockS"] and run.model_path == loaded[0]
    # a user's relative path means relative to their working directory
    monkeypatch.chdir(user)
    run = build_planning(PlanSettings("BlockS", model="models/BlockS"))
    assert loaded[-1] == Path("models/BlockS") and loaded[-1].resolve() == (
        user / "models" / "BlockS").resolve()
    # the real grid: its cells' bundles under this checkout, wherever the command runs
    from training.paths import MODELS_DIR, REPO_ROOT
    monkeypatch.undo()
    real = Cell("BlockS-hard", "elast", "", 0)
    if MODELS_DIR == REPO_ROOT / "models":
        assert real.settings.model == "models/BlockS"
        assert Path(real.planning_settings.model) == REPO_ROOT / "models" / "BlockS"


def test_a_chunk_runs_on_the_absolute_bundle_and_stores_the_relative_one(tmp_path,
                                                                          monkeypatch):
    import elast_cli.planning as planning
    from elast_cli.report.runner import run_chunk
    seen = []
    monkeypatch.setattr(planning, "single_thread", lambda: None)
    monkeypatch.setattr(planning, "build_planning", lambda s: seen.append(s) or s)
    monkeypatch.setattr(planning, "evaluate", lambda s, n, first_case, progress: {
        "model": s.model, "cases": []})
    monkeypatch.chdir(tmp_path)
    ch = chunks_of(Cell("BlockS-hard", "elast", "", 0), 50, 25)[1]
    res = run_chunk(ch)
    assert seen == [ch.cell.planning_settings] and Path(seen[0].model).is_absolute()
    assert res["model"] == ch.cell.settings.model and res["command"] == ch.command


def _fake_result(n, first, success):
    return {"success_rate": sum(success) / n, "cases": [
        {"case": first + i, "seed": first + i, "success": s, "steps": 10 + i,
         "end_reason": "success" if s else "n_max", "planning_times": [0.1, 0.2],
         "n_approximate": 0, "final_distance": 0.0} for i, s in enumerate(success)]}


def test_store_results_md_and_staleness(tmp_path, monkeypatch):
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    bundle = tmp_path / "models" / "BlockS"
    bundle.mkdir(parents=True)
    (bundle / "config.json").write_text(json.dumps({"weights_sha256": "aaa"}))
    store = GridStore(tmp_path / "grid")
    cell = Cell("BlockS-hard", "elast", "", 0)
    chs = chunks_of(cell, 4, 2)
    assert [c.first for c in chs] == [0, 2]
    store.save(chs[0], _fake_result(2, 0, [True, True]) | {"model_sha256": "aaa"})
    cells = [cell, Cell("BlockS-hard", "cem", "", 0)]
    md = write_results_md(tmp_path / "R.md", store, cells, cases=4, chunk=2).read_text()
    assert "running (s0: 2 cases)" in md and "not run" in md
    store.save(chs[1], _fake_result(2, 2, [True, False]) | {"model_sha256": "aaa"})
    md = write_results_md(tmp_path / "R.md", store, cells, cases=4, chunk=2).read_text()
    assert "| ELAST | 75 (1/3 seeds: s0) |" in md
    assert "elast evaluate BlockS --difficulty hard --planner elast" in md
    # the model is retrained: its stored chunks no longer count
    (bundle / "config.json").write_text(json.dumps({"weights_sha256": "bbb"}))
    assert store.load(chs[0]) is None
    md = write_results_md(tmp_path / "R.md", store, cells, cases=4, chunk=2).read_text()
    assert "75 (1/3 seeds: s0)" not in md and "| ELAST | not run |" in md


def test_a_chunk_of_another_replan_interval_is_stale(tmp_path, monkeypatch):
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    store = GridStore(tmp_path / "grid")
    ch = chunks_of(Cell("BlockS-hard", "elast", "", 0), 2, 2)[0]
    store.save(ch, _fake_result(2, 0, [True, True]) | {"n_replan": 50})  # BlockS's default
    assert store.load(ch) is not None
    store.save(ch, _fake_result(2, 0, [True, True]) | {"n_replan": 25})
    assert store.load(ch) is None


def test_report_dry_run_lists_the_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    from elast_cli.main import main
    main(["report", "--dry-run", "--tasks", "BlockParam", "--methods", "gcbc", "--seeds", "0",
          "--results", str(tmp_path / "grid")])
    out = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert out["chunks_todo"] == 4 and out["datasets"] == ["BlockParam"]
    assert out["train"] == [str(tmp_path / "models" / "BlockParam")]
    assert out["baselines"] == [f"{tmp_path / 'models' / 'BlockParam'}:gcbc"]


def test_a_chunk_planned_with_other_defaults_is_stale(tmp_path, monkeypatch):
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    store = GridStore(tmp_path / "grid")
    cell = Cell("BlockAsym", "elast", "no_rewire", 0)
    ch = chunks_of(cell, 2, 2)[0]
    want = report.expected_planner_cfg(cell)
    assert want["rewire"] is False and want["n_iter"] > 0
    store.save(ch, _fake_result(2, 0, [True, False]) | {"planner_cfg": want})
    assert store.load(ch) is not None
    store.save(ch, _fake_result(2, 0, [True, False]) | {"planner_cfg": want | {"n_iter": 5}})
    assert store.load(ch) is None
    cem = Cell("BlockS-hard", "cem", "I=3,H=25,K=100", 0)
    assert report.expected_planner_cfg(cem)["candidates"] == 100
    assert report.expected_planner_cfg(cem)["elite"] == 10


def test_chunks_of_the_policy_executor_are_stale_where_the_task_takes_progress(tmp_path,
                                                                             monkeypatch):
    """A tree planner's chunk records its executor and the progress executor's settings; a
    chunk stored before they were (the policy executor, nothing on progress) is current on
    Reach and stale on PlanarArm, whose default is now the progress executor."""
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    store = GridStore(tmp_path / "grid")
    for task, method, current in (("Reach", "elast", True), ("Reach", "rrt", True),
                                  ("PlanarArm", "elast", False), ("PlanarArm", "est", False)):
        cell = Cell(task, method, "", 0)
        want = report.expected_planner_cfg(cell)
        assert (want["mpc_progress"] is None) == current
        if not current:
            assert want["mpc_executor"] == "progress"
            assert want["mpc_progress"] == {"window": 8, "tube": 1.0, "candidates": 256}
        ch = chunks_of(cell, 2, 2)[0]
        old = {k: v for k, v in want.items() if k != "mpc_progress"} | {"mpc_executor": "policy"}
        store.save(ch, _fake_result(2, 0, [True, False]) | {"planner_cfg": old})
        assert (store.load(ch) is not None) == current
        store.save(ch, _fake_result(2, 0, [True, False]) | {"planner_cfg": want})
        assert store.load(ch) is not None
        tube = want | {"mpc_progress": {"window": 8, "tube": 2.0, "candidates": 256}}
        store.save(ch, _fake_result(2, 0, [True, False]) | {"planner_cfg": tube})
        assert store.load(ch) is None


def test_chunks_stored_before_feedback_was_recorded(tmp_path, monkeypatch):
    """A model-based chunk without ``mpc_feedback`` ran without execution feedback: still
    current where feedback is off by default, stale where it is on (BlockParam8)."""
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    store = GridStore(tmp_path / "grid")
    for task, method, current in (("BlockS-hard", "elast", True), ("BlockS-hard", "cem", True),
                                  ("BlockParam8", "elast", False),
                                  ("BlockParam8", "rrt", False)):
        cell = Cell(task, method, "", 0)
        want = report.expected_planner_cfg(cell)
        assert (want["mpc_feedback"] is None) == current
        ch = chunks_of(cell, 2, 2)[0]
        old = {k: v for k, v in want.items() if k != "mpc_feedback"}
        store.save(ch, _fake_result(2, 0, [True, False]) | {"planner_cfg": old})
        assert (store.load(ch) is not None) == current
        store.save(ch, _fake_result(2, 0, [True, False]) | {"planner_cfg": want})
        assert store.load(ch) is not None
    # the goal policies have no model to correct: nothing recorded, nothing stale
    assert report.expected_planner_cfg(Cell("BlockParam8", "gcbc", "", 0)) == {}
    # the command-line override is what a chunk records
    from elast_cli.planning import PlanSettings, planner_cfg
    for flag, on in (("off", False), ("on", True)):
        for planner in ("elast", "cem"):
            args = build_parser().parse_args(["evaluate", "BlockParam8", "--planner", planner,
                                              "--feedback", flag])
            assert (planner_cfg(PlanSettings.from_args(args))["mpc_feedback"] is not None) == on


def test_a_filtered_run_still_writes_the_whole_grid(tmp_path, monkeypatch):
    """--tasks/--methods/--seeds choose what runs; RESULTS.md always shows every task."""
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    from elast_cli.main import main
    out = tmp_path / "R.md"
    main(["report", "--write-only", "--tasks", "BlockS-hard", "--methods", "elast",
          "--seeds", "1", "--results", str(tmp_path / "grid"), "--out", str(out)])
    md = out.read_text()
    headers = [part.split("\n")[2] for part in md.split("## Success rate (%), ")[1:]]
    assert len(headers) == len(report.TASK_GROUPS)
    for task in report.TASKS:
        assert sum(task in [c.strip() for c in h.split("|")] for h in headers) == 1, task
    assert "Generated by `elast report --write-only`" in md
    assert "| OMPL KPIECE1 |" in md


def test_tables_only_run_keeps_the_figures_of_the_last_figures_run(tmp_path, monkeypatch):
    """A run without --figures (a filtered grid run, --write-only) keeps listing the figures
    the last --figures run drew, as long as their pictures exist."""
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    from elast_cli.main import main
    docs = tmp_path / "docs"
    (docs / "img").mkdir(parents=True)
    (docs / "img" / "a.png").write_bytes(b"png")
    (docs / "img" / report.FIGURE_INDEX).write_text(json.dumps(
        {"Picture A": "img/a.png", "Picture B, since deleted": "img/b.png"}))
    out = docs / "RESULTS.md"
    main(["report", "--write-only", "--results", str(tmp_path / "grid"), "--out", str(out)])
    md = out.read_text()
    assert "## Figures" in md and "![Picture A](img/a.png)" in md
    assert "Picture B" not in md
    (docs / "img" / "a.png").unlink()
    main(["report", "--write-only", "--results", str(tmp_path / "grid"), "--out", str(out)])
    assert "## Figures" not in out.read_text()


def test_a_chunk_planned_under_a_time_cap_is_stale(tmp_path, monkeypatch):
    """Stock-planner chunks of the 1 s cap depend on the machine's load: rerun them."""
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    store = GridStore(tmp_path / "grid")
    cell = Cell("BlockAsym", "rrt", "", 0)
    ch = chunks_of(cell, 2, 2)[0]
    store.save(ch, _fake_result(2, 0, [True, False]) | {"time_limit_s": 1.0})
    assert store.load(ch) is None
    store.save(ch, _fake_result(2, 0, [True, False]) | {"time_limit_s": None})
    assert store.load(ch) is not None


def test_a_chunk_of_a_retrained_baseline_or_proposal_is_stale(tmp_path, monkeypatch):
    """A cell that needs a companion (a GCBC baseline, the action proposal) records its
    checksum; retraining the companion beside an unchanged model makes the chunk stale."""
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    bundle = tmp_path / "models" / "BlockS"
    (bundle / "baselines" / "gcbc").mkdir(parents=True)
    (bundle / "config.json").write_text(json.dumps({"weights_sha256": "aaa"}))
    base = bundle / "baselines" / "gcbc" / "config.json"
    base.write_text(json.dumps({"weights_sha256": "ccc"}))
    store = GridStore(tmp_path / "grid")
    cell = Cell("BlockS-hard", "gcbc", "", 0)
    assert report.companion_dir(cell) == base.parent
    assert report.companion_dir(Cell("BlockS-hard", "elast", "learned_actions", 0)) == \
        bundle / "proposal"
    assert report.companion_dir(Cell("BlockS-hard", "elast", "", 0)) is None
    ch = chunks_of(cell, 2, 2)[0]
    store.save(ch, _fake_result(2, 0, [True, False]) | {"model_sha256": "aaa",
                                                         "companion_sha256": "ccc"})
    assert store.load(ch) is not None
    base.write_text(json.dumps({"weights_sha256": "ddd"}))
    assert store.load(ch) is None
    # chunks stored before companions were recorded keep counting
    store.save(ch, _fake_result(2, 0, [True, False]) | {"model_sha256": "aaa"})
    assert store.load(ch) is not None


def test_the_cli_and_training_agree_on_the_shipped_models():
    pytest.importorskip("torch")
    from elast_cli.common import MODELS_DIR
    from training.bundle import SHIPPED_MODELS_DIR
    assert MODELS_DIR == SHIPPED_MODELS_DIR


def test_the_grid_and_the_cli_parser_need_no_simulator():
    """The unit tier runs without pybullet and mujoco: the grid's cells, their commands and
    their expected planner configs come from names and configs alone."""
    import subprocess
    import sys
    code = ("import sys; sys.modules['pybullet'] = None; sys.modules['mujoco'] = None\n"
            "from elast_cli import report\n"
            "cells = report.build_grid()\n"
            "cfg = report.expected_planner_cfg(report.Cell('PlanarArm', 'elast', '', 0))\n"
            "assert cfg['n_iter'] > 0 and len(cells) > 300\n"
            # the report package stands on its own: `elast_cli.main` imports it, not back
            "assert 'elast_cli.main' not in sys.modules, 'the report imported elast_cli.main'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def test_an_interrupted_grid_task_stops_its_child_process():
    """A Ray task that runs `elast collect|train` in a child process stops the child when it
    is interrupted, so no training outlives the grid run into a directory a rerun resumes."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from elast_cli.report.runner import run_child
    pid_file = Path(os.environ.get("TMPDIR", "/tmp")) / f"child_{os.getpid()}.pid"
    code = (f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); "
            "time.sleep(60)")

    def interrupt(*_):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, interrupt)
    signal.alarm(2)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_child([sys.executable, "-c", code])
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    pid = int(pid_file.read_text())
    pid_file.unlink()
    time.sleep(0.2)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # gone (terminated and reaped)
    r = run_child([sys.executable, "-c", "import sys; print('out'); sys.exit(3)"])
    assert isinstance(r, subprocess.CompletedProcess) and r.returncode == 3
    assert r.stdout.strip() == "out"


def test_sampler_variants_differ_from_each_task_default():
    """A sampler variant is a comparison: it never runs where it is the task's default
    sampler (that is the main ELAST cell), and it needs the proposal exactly when its
    sampler is a learned one, as the main cell of a task whose default is learned does."""
    for variant, sampler in report.grid.SAMPLER_VARIANTS.items():
        for task in report.ABLATION_GRID[variant][0]:
            assert Cell(task, "elast").sampler != sampler, (variant, task)
            c = Cell(task, "elast", variant, 0)
            assert c.sampler == sampler
            assert c.baseline == (None if sampler == "uniform" else "proposal")
    assert Cell("Drawer", "elast").baseline == "proposal"  # its default is learned_goal
    assert Cell("BlockS-hard", "elast").baseline is None
    assert Cell("Drawer", "rrt").sampler is None
