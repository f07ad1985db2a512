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
        bm.addPlanner(ELAST(prob.si, fake, ElastCfg(n_iter=1500),
                              builtin_checker=prob.builtin_checker))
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


def test_many_benchmark_runs_do_not_crash_or_grow(fake, query, tmp_path, monkeypatch):
    """A short version of tests/ompl/benchmark_soak.py (run that one for 1000+ runs)."""
    import os

    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    monkeypatch.chdir(tmp_path)
    cfg = ElastCfg(n_iter=200)
    rss = []
    with build_problem(fake, *query, cfg) as prob:
        for _ in range(3):
            bm = ot.Benchmark(prob.ss, "soak")
            bm.addPlanner(ELAST(prob.si, fake, cfg, builtin_checker=prob.builtin_checker))
            bm.benchmark(ot.Request(0.05, 4096.0, 40, 0.05, False, False, False))
            assert len(bm.getRecordedExperimentData().planners[0].runs) == 40
            del bm
            rss.append(rss_mb())
    assert rss[-1] - rss[0] < 3.0
