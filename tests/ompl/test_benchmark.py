"""ELAST beside the stock planners under ompl.tools.Benchmark."""

import numpy as np
from ompl import control as oc
from ompl import tools as ot

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.elast import ELAST
from elast_ompl.problem import build_problem


def test_benchmark_runs_elast_and_stock_planners(fake, query, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # Benchmark may write console logs
    with build_problem(fake, *query, ElastCfg(n_iter=1500)) as prob:
        bm = ot.Benchmark(prob.ss, "latent")
        bm.addPlanner(ELAST(prob.si, fake, ElastCfg(n_iter=1500)))
        bm.addPlanner(oc.RRT(prob.si))
        bm.addPlanner(oc.KPIECE1(prob.si))
        req = ot.Request(0.3, 4096.0, 5, 0.05, False, False, False)
        bm.benchmark(req)
        exp = bm.getRecordedExperimentData()
        names = [p.name for p in exp.planners]
        runs = {p.name: [r.to_dict() for r in p.runs] for p in exp.planners}
        del bm, exp, req
    assert names == ["control_ELAST", "control_RRT", "control_KPIECE1"]
    assert all(len(r) == 5 for r in runs.values())
    elast = runs["control_ELAST"]
    assert all(float(r["time REAL"]) < 1.0 for r in elast)
    assert all(r["status ENUM"] in ("5", "6") for r in elast)  # approximate or exact
    # ELAST exposes no PlannerData (on purpose): OMPL records an empty graph
    assert all(r["graph states INTEGER"] == "0" for r in elast)
    lengths = [float(r["solution length REAL"]) for r in elast]
    assert np.all(np.array(lengths) > 0)
