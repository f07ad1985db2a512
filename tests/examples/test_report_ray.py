"""`elast report` end to end on a local Ray instance: a tiny grid on the shipped BlockS
model, then a rerun that resumes (runs nothing) and rewrites RESULTS.md."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.pybullet, pytest.mark.ompl]

ROOT = Path(__file__).resolve().parents[2]


def _args(tmp_path, *extra):
    return [sys.executable, "-m", "elast_cli.main", "report", "--tasks", "BlockS-medium",
            "--methods", "elast,cem", "--seeds", "0", "--no-sweeps", "--cases", "2",
            "--chunk", "1", "--cpus", "2", "--results", str(tmp_path / "grid"),
            "--out", str(tmp_path / "RESULTS.md"), *extra]


def _report(tmp_path, *extra):
    args = _args(tmp_path, *extra)
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    r = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "leaked" not in r.stderr
    return r.stdout


def test_report_runs_resumes_and_writes_results(tmp_path):
    out = _report(tmp_path)
    assert "4 to run" in out and out.count("success") >= 4
    stored = sorted((tmp_path / "grid").rglob("cases_*.json"))
    assert len(stored) == 4
    chunk = json.loads(stored[0].read_text())
    assert chunk["command"].startswith("elast evaluate BlockS --difficulty medium")
    assert chunk["model_sha256"] and len(chunk["cases"]) == 1
    md = (tmp_path / "RESULTS.md").read_text()
    assert "| ELAST |" in md and "(1/3 seeds: s0)" in md
    rows = {ln.split("|")[1].strip(): ln.split("|")[2].strip()
            for ln in md.split("## Success rate (%), block tasks")[1].split("##")[0].splitlines()
            if ln.startswith("| ") and not ln.startswith("| method")}
    # the whole grid is written; the two methods run have their BlockS-medium cell filled
    assert "1/3 seeds: s0" in rows["ELAST"] and "1/3 seeds: s0" in rows["CPC-CEM"], rows
    assert rows["OMPL RRT"] == "not run"

    stored[0].unlink()  # an interrupted grid: one chunk missing
    out = _report(tmp_path)
    assert "3 chunks stored, 1 to run" in out
    assert len(list((tmp_path / "grid").rglob("cases_*.json"))) == 4


def test_report_stops_cleanly_on_sigterm(tmp_path):
    """SIGTERM (or Ctrl-C) stops the grid, keeps the finished chunks, writes RESULTS.md
    from them and exits 130."""
    import signal
    import time
    args = _args(tmp_path, "--cases", "8")
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    lines = []
    t0 = time.time()
    for line in proc.stdout:  # wait for the first finished chunk
        lines.append(line)
        if line.startswith("[1/"):
            break
        assert time.time() - t0 < 300, "".join(lines)
    proc.send_signal(signal.SIGTERM)
    rest, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, "".join(lines) + rest
    assert "interrupted" in rest and "rerun the same command to resume" in rest
    stored = list((tmp_path / "grid").rglob("cases_*.json"))
    assert 1 <= len(stored) < 16
    for p in stored:
        json.loads(p.read_text())  # complete files only
    assert (tmp_path / "RESULTS.md").exists()
