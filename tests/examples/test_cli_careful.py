"""The `elast` command refuses careless input in one line, before any work, and loses no
finished work when interrupted."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from elast_cli import planning
from elast_cli.main import main

ROOT = Path(__file__).resolve().parents[2]
ELAST = [sys.executable, "-m", "elast_cli.main"]

# (arguments, exit status, what the one line must say); every one refused before work
REFUSALS = [
    (["evaluate", "BlockS", "--cases", "-1"], 2, "--cases: must be >= 1"),
    (["evaluate", "BlockS", "--n-iter", "0"], 2, "--n-iter: must be >= 1"),
    (["evaluate", "BlockS", "--seed", "-1"], 2, "--seed: must be >= 0"),
    (["evaluate", "BlockS", "--first-case", "-2"], 2, "--first-case: must be >= 0"),
    (["evaluate", "BlockS", "--time-limit", "nan"], 2, "--time-limit: must be positive"),
    (["evaluate", "BlockS", "--tau-t", "4"], 2, "--tau-t: invalid choice"),
    (["evaluate", "BlockS", "--tau-e", "90"], 2, "--tau-e: invalid choice"),
    (["evaluate", "BlockS", "--difficulty", "extreme"], 2, "BlockS has easy, medium, hard"),
    (["evaluate", "BlockS", "--planner", "astar"], 2, "unknown planner 'astar'"),
    (["evaluate", "BlockS", "--json", "."], 2, "is a directory; give a file path"),
    (["plan", "BlockS", "--out", "afile"], 2, "is a file, not a directory"),
    (["plan", "BlockS", "--difficulty", "nope", "--out", "newdir"], 2, "has easy, medium"),
    (["benchmark", "BlockS", "--planners", "cem", "--out", "b"], 2, "not OMPL planners"),
    (["benchmark", "BlockS", "--runs", "0", "--out", "b"], 2, "--runs: must be >= 1"),
    (["collect", "BlockS", "--out", "afile"], 2, "is a file, not a directory"),
    (["collect", "BlockS", "--episodes", "0", "--out", "d"], 2, "--episodes: must be >= 1"),
    (["train", "BlockS", "--data", "nowhere", "--out", "m"], 1, "no dataset directory"),
    (["report", "--tasks", "BlockZ", "--write-only"], 2, "--tasks BlockZ: not in the grid"),
    (["report", "--methods", "elastt", "--write-only"], 2, "--methods elastt: not in the grid"),
    (["report", "--seeds", "0,9", "--write-only"], 2, "the grid's training seeds are"),
    (["evaluate", "NoSuchEnv"], 2, "unknown environment 'NoSuchEnv'"),
    (["evaluate", "BlockS", "--planner", "gcbc", "--action-sampler", "learned"], 2,
     "samples no actions"),
    (["evaluate", "BlockS", "--action-sampler", "thin"], 2, "--action-sampler: invalid choice"),
    (["evaluate", "BlockS", "--proposal-uniform-fraction", "1.5"], 2, "must lie in [0, 1]"),
    (["evaluate", "BlockS", "--control-duration", "0"], 2, "give N or MIN-MAX model steps"),
    (["evaluate", "BlockS", "--control-duration", "5-2"], 2, "with MIN <= MAX"),
    (["evaluate", "BlockS", "--control-duration", "two"], 2, "give N or MIN-MAX"),
    (["evaluate", "BlockS", "--step-cost", "-1"], 2, "--step-cost: must be >= 0"),
    (["evaluate", "BlockS", "--executor", "teleport"], 2, "--executor: invalid choice"),
    (["evaluate", "BlockS", "--n-replan", "0"], 2, "--n-replan: must be >= 1"),
    (["evaluate", "BlockS", "--planner", "cem", "--control-duration", "3"], 2,
     "the cem baseline grows no tree"),
    (["evaluate", "BlockS", "--planner", "gcbc", "--executor", "plan"], 2,
     "executes and replans on its own schedule"),
    (["evaluate", "BlockS", "--planner", "cem", "--n-replan", "10"], 2,
     "the cem baseline grows no tree"),
    (["benchmark", "BlockS", "--executor", "plan", "--out", "b"], 2,
     "--executor belongs to MPC episodes"),
    (["evaluate", "BlockS", "--progress-tube", "1.5"], 2,
     "this run's executor is 'policy': add --executor progress"),
    (["evaluate", "PlanarArm", "--executor", "plan", "--progress-window", "4"], 2,
     "this run's executor is 'plan'"),
    (["evaluate", "BlockS", "--executor", "progress", "--progress-tube", "-1"], 2,
     "--progress-tube: must be positive and finite"),
    (["evaluate", "BlockS", "--planner", "gcbc", "--progress-window", "4"], 2,
     "the gcbc baseline grows no tree"),
]


@pytest.mark.parametrize("argv,status,says", REFUSALS, ids=[" ".join(a) for a, _, _ in REFUSALS])
def test_a_careless_command_is_refused_in_one_line(tmp_path, capsys, argv, status, says):
    (tmp_path / "afile").write_text("x")
    import os
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse's own refusals
            rc = e.code
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err.strip()
    assert rc == status, err
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    assert says in err, err
    assert not (tmp_path / "newdir").exists()  # refused before an output was made


def test_an_interrupted_evaluation_keeps_its_cases_and_resumes(tmp_path, monkeypatch):
    """Ctrl-C after the first case: that case is on disk, the command says how to go on,
    and the same command then gives the JSON of an uninterrupted run."""
    argv = ["evaluate", "BlockS", "--difficulty", "easy", "--cases", "2", "--n-iter", "800",
            "--quiet"]
    main(argv + ["--json", str(tmp_path / "whole.json")])
    whole = json.loads((tmp_path / "whole.json").read_text())

    real, calls = planning.run_case, []

    def run_then_interrupt(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    out = tmp_path / "e.json"
    monkeypatch.setattr(planning, "run_case", run_then_interrupt)
    with pytest.raises(SystemExit) as e:
        main(argv + ["--json", str(out)])
    assert e.value.code == 130 and not out.exists()
    kept = (tmp_path / "e.json.cases.jsonl").read_text().splitlines()
    assert len(kept) == 2  # the settings and the finished case
    monkeypatch.setattr(planning, "run_case", real)
    assert main(argv + ["--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["resumed_cases"] == 1 and not (tmp_path / "e.json.cases.jsonl").exists()
    key = ("case", "seed", "success", "steps", "end_reason", "final_distance")
    assert [[c[k] for k in key] for c in res["cases"]] == [[c[k] for k in key]
                                                            for c in whole["cases"]]
    # another command's log is not mixed in
    (tmp_path / "e.json.cases.jsonl").write_text(kept[0] + "\n")
    assert main(argv[:-1] + ["--n-iter", "900", "--json", str(out)]) == 2


def test_interrupting_a_subprocess_is_one_line(tmp_path):
    """SIGTERM to `elast evaluate` ends it with status 130 and a line saying what was kept."""
    import signal
    import time
    p = subprocess.Popen(ELAST + ["evaluate", "BlockS", "--cases", "50", "--quiet", "--json",
                                  str(tmp_path / "e.json")], cwd=tmp_path,
                         stderr=subprocess.PIPE, text=True)
    time.sleep(12)
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=120)[1]
    assert p.returncode == 130, err
    assert "Traceback" not in err and "rerun the same command to resume" in err, err


pytestmark = [pytest.mark.slow, pytest.mark.pybullet, pytest.mark.ompl]


def test_learned_actions_without_a_proposal_are_refused_before_work(tmp_path, capsys):
    import shutil
    bundle = tmp_path / "BlockS"
    shutil.copytree(ROOT / "models" / "BlockS", bundle,
                    ignore=shutil.ignore_patterns("proposal", "baselines"))
    out = tmp_path / "eval.json"
    rc = main(["evaluate", "BlockS", "--model", str(bundle), "--action-sampler", "learned",
               "--json", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.startswith("error: --action-sampler learned") and "\n" not in err
    assert "elast train-proposal" in err and not out.exists()




def test_a_task_whose_default_needs_a_proposal_refuses_a_model_without_one(tmp_path, capsys):
    """Drawer's default planner settings draw expansions from the learned goal proposal: a
    bundle without one is refused before any episode, saying how to go on."""
    import shutil
    bundle = tmp_path / "Drawer"
    shutil.copytree(ROOT / "models" / "Drawer", bundle,
                    ignore=shutil.ignore_patterns("proposal", "baselines"))
    out = tmp_path / "eval.json"
    rc = main(["evaluate", "Drawer", "--model", str(bundle), "--cases", "1", "--json", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "by default" in err and "--action-sampler uniform" in err, err
    assert "elast train-proposal" in err and not out.exists() and "\n" not in err
