"""`elast report --planner-arena`: the stored grid as OMPL benchmark logs and a database
built by OMPL's own log parser, every method (baselines included) a planner."""

from __future__ import annotations

import json
import sqlite3

from elast_cli import report
from elast_cli.report import Cell, GridStore, chunks_of


def _rows(first, success, cfg):
    return {"success_rate": sum(success) / len(success), "planner_cfg": cfg,
            "cases": [{"case": first + i, "seed": first + i, "success": s, "steps": 10 + i,
                       "end_reason": "success" if s else "n_max",
                       "planning_times": [0.1, 0.2], "n_approximate": int(not s),
                       "final_distance": 0.1 * i} for i, s in enumerate(success)]}


def test_the_grid_opens_as_a_planner_arena_database(tmp_path, monkeypatch):
    monkeypatch.setattr(report.grid, "MODELS_DIR", tmp_path / "models")
    store = GridStore(tmp_path / "grid")
    cells = [Cell("BlockS-hard", "elast", "", 0), Cell("BlockS-hard", "elast", "", 1),
             Cell("BlockS-hard", "cem", "", 0), Cell("BlockS-hard", "gcbc", "", 0),
             Cell("Reach", "elast", "", 0), Cell("BlockS-hard", "elast", "no_rewire", 0)]
    for c in cells:
        ch = chunks_of(c, 2, 2)[0]
        store.save(ch, _rows(0, [True, c.method != "gcbc"], report.expected_planner_cfg(c)))
    db = report.write_planner_arena(tmp_path / "arena", store, cells, cases=2, chunk=2)
    assert json.loads((tmp_path / "arena" / "index.json").read_text())["db"] == "grid.db"
    con = sqlite3.connect(db)
    got = {(e, p): (n, s) for e, p, n, s in con.execute(
        "select e.name, p.name, count(*), sum(r.solved) from runs r join experiments e on "
        "r.experimentid = e.id join plannerConfigs p on r.plannerid = p.id "
        "group by e.name, p.name")}
    assert got == {("BlockS-hard", "ELAST"): (4, 4), ("BlockS-hard", "CPC-CEM"): (2, 2),
                   ("BlockS-hard", "CPC-GCBC"): (2, 1), ("Reach", "ELAST"): (2, 2),
                   ("BlockS-hard", "ELAST[no_rewire]"): (2, 2)}
    seeds = {s for (s,) in con.execute("select distinct training_seed from runs")}
    assert seeds == {0, 1}
    times = [t for (t,) in con.execute("select time from runs")]
    assert all(abs(t - 0.3) < 1e-9 for t in times)
    n_iter = report.expected_planner_cfg(cells[0])["n_iter"]
    settings = {}
    for p, st in con.execute("select name, settings from plannerConfigs"):
        settings.setdefault(p, []).append(st)  # one row per task's settings
    assert any(f"n_iter = {n_iter}" in st for st in settings["ELAST"])
    assert "rewire = False" in settings["ELAST[no_rewire]"][0]
    con.close()
