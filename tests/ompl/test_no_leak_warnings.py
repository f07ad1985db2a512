"""A user script must never see nanobind's "leaked instance" pages at exit."""

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent('''
    import numpy as np
    from ompl import tools as ot
    from elast_ompl import ElastCfg, ELAST, build_problem, plan_with
    from elast_ompl.testing import FakeLatentModel

    model = FakeLatentModel()
    z_start, z_goal = model.embed(np.array([[-0.6, -0.6], [0.6, -0.6]]))
    # module-level objects, as in a user's script
    with build_problem(model, z_start, z_goal, ElastCfg(n_iter=8000), planner="elast") as prob:
        res = prob.solve()
        ss = prob.ss
        sol = ss.getSolutionPath()
        n_states = sol.getStateCount()
        del sol, ss
    print("elast", res.status.value, n_states)
    for name in ("rrt", "est", "kpiece1"):
        print(name, plan_with(name, model, z_start, z_goal, ElastCfg(n_iter=800)).status.value)
    # left open on purpose: the atexit hook must release it
    prob2 = build_problem(model, z_start, z_goal, ElastCfg(n_iter=500), planner="rrt")
    res2 = prob2.solve()
    if MODE == "benchmark":
        with build_problem(model, z_start, z_goal, ElastCfg(n_iter=500)) as prob3:
            bm = ot.Benchmark(prob3.ss, "x")
            bm.addPlanner(ELAST(prob3.si, model, ElastCfg(n_iter=500),
                                  builtin_checker=prob3.builtin_checker))
            bm.benchmark(ot.Request(0.2, 1024.0, 3, 0.05, False, False, False))
            del bm
    print("done")
''')


def run(mode: str, tmp_path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", f"MODE = {mode!r}\n" + SCRIPT],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path, check=False)


def test_script_exits_without_leak_warnings(tmp_path):
    out = run("plain", tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "done" in out.stdout and "elast exact" in out.stdout
    assert "leak" not in out.stderr.lower(), out.stderr[-2000:]


def test_benchmark_script_exits_without_leak_warnings(tmp_path):
    out = run("benchmark", tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "leak" not in out.stderr.lower(), out.stderr[-2000:]
