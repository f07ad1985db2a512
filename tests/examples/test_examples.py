"""Each tutorial and the `elast` command run end to end on the shipped BlockS model."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.slow, pytest.mark.pybullet, pytest.mark.ompl]


def _run(args, tmp_path, timeout=600):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    r = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=timeout,
                       env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "leaked" not in r.stderr, r.stderr[-3000:]  # nanobind leak warnings
    return r


def test_plan_blocks_example(tmp_path):
    r = _run([sys.executable, str(ROOT / "examples" / "plan_blocks.py"), "--test",
              "--out", str(tmp_path / "out")], tmp_path)
    assert "first query  elast" in r.stdout and "execute      rrt" in r.stdout
    for name in ("elast", "rrt"):
        assert (tmp_path / "out" / f"plan_{name}.png").stat().st_size > 5000
        assert (tmp_path / "out" / f"episode_{name}.gif").stat().st_size > 1000


def test_cli_evaluate_and_plan(tmp_path):
    elast = [sys.executable, "-m", "elast_cli.main"]
    _run(elast + ["evaluate", "BlockS", "--planner", "elast", "--cases", "2", "--n-iter",
                  "1500", "--difficulty", "easy", "--seed", "1", "--json",
                  str(tmp_path / "e.json"), "--quiet"], tmp_path)
    res = json.loads((tmp_path / "e.json").read_text())
    assert res["n_cases"] == 2 and len(res["cases"]) == 2
    assert 0.0 <= res["success_rate"] <= 1.0 and res["planning_time_median_s"] > 0
    assert {"seed", "success", "steps"} <= set(res["cases"][0])
    _run(elast + ["plan", "BlockS", "--planner", "kpiece", "--difficulty", "easy", "--n-iter",
                  "800", "--out", str(tmp_path / "p")], tmp_path)
    assert (tmp_path / "p" / "episode_kpiece.gif").exists()
    # `elast plan --case 1` replays case 1 of that evaluation: same task, same planner seeds
    _run(elast + ["plan", "BlockS", "--planner", "elast", "--difficulty", "easy", "--n-iter",
                  "1500", "--seed", "1", "--case", "1", "--out", str(tmp_path / "c")], tmp_path)
    summary = json.loads((tmp_path / "c" / "summary_elast.json").read_text())
    case = res["cases"][1]
    assert summary["case_seed"] == case["seed"] == 100_001
    assert (summary["success"], summary["steps"], summary["final_distance"]) == (
        case["success"], case["steps"], case["final_distance"])
    assert summary["planning_times_s"] and len(summary["planning_times_s"]) == len(
        case["planning_times"])


def test_cli_benchmark_builds_database(tmp_path):
    import sqlite3
    elast = [sys.executable, "-m", "elast_cli.main"]
    r = _run(elast + ["benchmark", "BlockS", "--planners", "elast,rrt", "--runs", "2",
                      "--time-limit", "0.3", "--n-iter", "1000", "--ablation", "no_rewire",
                      "--out", str(tmp_path / "b")], tmp_path)
    summary = json.loads(r.stdout)  # stdout is the JSON alone: OMPL's progress went elsewhere
    assert set(summary["planners"]) == {"ELAST_no_rewire", "RRT"}
    con = sqlite3.connect(tmp_path / "b" / "benchmark.db")
    cols = [row[1] for row in con.execute("pragma table_info(runs)")]
    assert "final_latent_distance_to_goal" in cols and "tree_size" in cols
    assert con.execute("select count(*) from runs").fetchone()[0] == 4
    # the experiment's name is kept whole and the planner settings are its parameters
    exp_cols = [row[1] for row in con.execute("pragma table_info(experiments)")]
    name, n_iter, rewire = con.execute("select name, n_iter, rewire from experiments").fetchone()
    assert name == "BlockS_latent_query" and n_iter == 1000 and rewire == 0, exp_cols
    planners = {row[0] for row in con.execute("select name from plannerConfigs")}
    assert any("ELAST_no_rewire" in p for p in planners), planners
    con.close()


def test_cli_errors_are_clear(tmp_path):
    elast = [sys.executable, "-m", "elast_cli.main"]
    r = subprocess.run(elast + ["plan", "NoSuchEnv", "--out", "x"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert r.returncode != 0 and "BlockS" in (r.stderr + r.stdout)  # lists the known names
    r = subprocess.run(elast + ["evaluate", "BlockAsym", "--model", str(ROOT / "models" / "BlockS"),
                                "--cases", "1"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode != 0 and "not for elast/BlockAsym-v0" in (r.stderr + r.stdout)
    r = subprocess.run(elast + ["benchmark", "BlockS", "--feedback", "on", "--out", "b"],
                       cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode != 0 and "--feedback belongs to MPC episodes" in (r.stderr + r.stdout)
    r = subprocess.run(elast + ["evaluate", "BlockS", "--shortcut", "0", "--cases", "1"],
                       cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode != 0 and "must be >= 1" in (r.stderr + r.stdout)


@pytest.mark.parametrize("extra", [
    ["--planner", "cem", "--cem-iterations", "2", "--cem-candidates", "64", "--cem-elite", "8"],
    ["--planner", "gcbc"],
    ["--planner", "htm"],
    ["--planner", "elast", "--ablation", "no_rewire", "--n-iter", "1500"],
    ["--planner", "elast", "--shortcut", "1", "--n-iter", "1500"],
])
def test_cli_evaluate_baselines_and_ablations(tmp_path, extra):
    elast = [sys.executable, "-m", "elast_cli.main"]
    _run(elast + ["evaluate", "BlockS", "--cases", "1", "--difficulty", "easy", "--json",
                  str(tmp_path / "e.json"), "--quiet", *extra], tmp_path)
    res = json.loads((tmp_path / "e.json").read_text())
    assert res["planner"] == extra[1] and len(res["cases"]) == 1
    if "--ablation" in extra:
        assert res["planner_cfg"]["rewire"] is False and res["ablation"] == "no_rewire"
    assert res["shortcut"] == (1 if "--shortcut" in extra else
                               4 if extra[1] == "elast" else None)  # baselines: not theirs
    if extra[1] == "cem":
        assert res["planner_cfg"]["iterations"] == 2 and res["planner_cfg"]["horizon"] == 50


def test_cli_baseline_errors(tmp_path):
    elast = [sys.executable, "-m", "elast_cli.main"]
    r = subprocess.run(elast + ["evaluate", "BlockS", "--planner", "cem", "--ablation",
                                "no_rewire", "--cases", "1"], cwd=tmp_path, capture_output=True,
                       text=True)
    assert r.returncode != 0 and "does not apply" in r.stderr
    r = subprocess.run(elast + ["evaluate", "BlockS", "--planner", "cem", "--cem-elite", "5000",
                                "--cases", "1"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode != 0 and "elite" in r.stderr
    r = subprocess.run(elast + ["evaluate", "BlockS", "--planner", "cem", "--shortcut", "1",
                                "--cases", "1"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode != 0 and "--shortcut is the tree planners' executor" in r.stderr


def test_rewire_path_cost_example(tmp_path):
    r = _run([sys.executable, str(ROOT / "examples" / "rewire_path_cost.py"), "--queries", "2"],
             tmp_path)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["queries"] == 2
    for label in ("rewiring", "no rewiring"):
        assert 0 <= out[label]["exact"] <= 2 and out[label]["latent_cost_mean"] > 0


def test_own_model_example(tmp_path):
    """docs/API.md's example: a user's own gymnasium env and model, calibrated from its own
    transitions, planned and executed with run_episode."""
    r = _run([sys.executable, str(ROOT / "examples" / "own_model.py"), "--test"], tmp_path)
    assert "episode: success" in r.stdout, r.stdout
    # quiet_ompl("warn") in its main(): none of OMPL's per-plan Info lines
    info = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.startswith("Info:")]
    assert not info, info[:5]


def test_feedback_variant_records_its_thresholds(tmp_path):
    """examples/feedback_variant.py: its FIELD=VALUE replaces that FeedbackCfg field (the
    JSON records it and the script's own command); a wrong field or a task without feedback
    is one clear error."""
    script = str(ROOT / "examples" / "feedback_variant.py")
    out = tmp_path / "fb.json"
    _run([sys.executable, script, "radius=0.75", "--", "BlockParam", "--cases", "1",
          "--n-iter", "500", "--quiet", "--json", str(out)], tmp_path)
    d = json.loads(out.read_text())
    fb = d["planner_cfg"]["mpc_feedback"]
    assert fb["radius"] == 0.75 and fb["cos_min"] == 0.5  # the rest are the defaults
    assert d["command"].startswith("python examples/feedback_variant.py radius=0.75 -- BlockParam")
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    for args, says in ((["radius"], "FIELD=VALUE"), (["width=2"], "FIELD=VALUE"),
                       (["radius=abc"], "needs a number"), (["radius=-1"], "radius > 0"),
                       (["radius=1"], "without execution feedback")):
        r = subprocess.run([sys.executable, script, *args, "--", "BlockS", "--cases", "1",
                            "--n-iter", "300", "--quiet"], cwd=tmp_path, capture_output=True,
                           text=True, timeout=300, env=env)
        assert r.returncode != 0 and says in r.stderr, r.stderr[-2000:]


@pytest.mark.mujoco
def test_cable_markov_probe_measures_the_hidden_motion(tmp_path):
    """examples/cable_markov_probe.py: the moving cable's steps depend on velocities no frame
    shows; the quasi-static cable's do not."""
    pytest.importorskip("mujoco")
    script = str(ROOT / "examples" / "cable_markov_probe.py")
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    figures = {}
    for qs in ("false", "true"):
        r = subprocess.run([sys.executable, script, "--episodes", "2", "--steps", "6",
                            "--env-set", f"quasi_static={qs}"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=300, env=env)
        assert r.returncode == 0, r.stderr[-3000:]
        line = [ln for ln in r.stdout.splitlines() if "segments end" in ln][-1]
        figures[qs] = float(line.split("segments end ")[1].split(" mm")[0])
    assert figures["false"] > 0.5 and figures["true"] == 0.0
