"""Running the grid on Ray: every chunk not stored is one Ray task, after the datasets and
bundles it needs.

``plan_work`` says what is missing (chunks, bundles, companions, datasets); ``run_grid``
starts or joins Ray, submits the making of the missing datasets and models (the `elast
collect` / `train` / `train-proposal` / `train-baseline` commands, each resumable) and the
chunks that depend on them, and stores each chunk's result on the driver as it comes back.
A chunk runs ``elast_cli.planning.evaluate`` on its cell's settings in the worker.

Ray: a local instance by default (``cpus`` workers); ``address`` joins a cluster instead,
and nothing else changes. On a cluster every node needs this repository at the same path
with ``data/`` and ``models/`` on a shared filesystem (bundles are written where they are
trained); results travel back to the driver through Ray.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field

from elast_cli.common import bundle_sha
from elast_cli.report.grid import DATA_DIR, Cell, Chunk, chunks_of, companion_dir, model_dir
from elast_cli.report.store import GridStore

__all__ = ["Work", "plan_work", "run_grid", "run_chunk"]

#: the threads a Ray worker's libraries may use: one; each task is one CPU
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class Work:
    """What a grid run has to do: the chunks not stored, and the bundles (env, kind, seed),
    companions (env, seed, kind) and datasets (env) they need that are missing."""

    todo: list[Chunk]
    stored: int
    train: list[tuple[str, str, int]] = field(default_factory=list)
    baselines: list[tuple[str, int, str]] = field(default_factory=list)
    datasets: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        return {"chunks_todo": len(self.todo), "chunks_stored": self.stored,
                "train": [str(model_dir(*b)) for b in self.train],
                "baselines": [f"{model_dir(e, 'cpc', s)}:{k}" for e, s, k in self.baselines],
                "datasets": self.datasets}


def plan_work(cells: list[Cell], store: GridStore, cases: int, chunk: int) -> Work:
    """The missing chunks of ``cells`` and what they need made first."""
    every = [ch for c in cells for ch in chunks_of(c, cases, chunk)]
    todo = [ch for ch in every if store.load(ch) is None]
    pending = {ch.cell for ch in todo}
    bundles = sorted({(c.env, c.model_kind, c.seed) for c in pending})
    train = [b for b in bundles if not bundle_sha(model_dir(*b))]
    baselines = sorted({(c.env, c.seed, c.baseline) for c in pending
                        if c.baseline and not (companion_dir(c) / "config.json").exists()})
    datasets = sorted({b[0] for b in train} | {b[0] for b in baselines})
    return Work(todo, len(every) - len(todo), train, baselines, datasets)


# --- what a Ray task runs --------------------------------------------------------------
def run_child(cmd: list[str]) -> subprocess.CompletedProcess:
    """Run ``cmd`` to its end, capturing its output; if the caller is interrupted meanwhile
    (Ctrl-C, a cancelled Ray task), the child is stopped before the interruption goes on, so
    no training outlives the grid run beside a rerun that resumes the same directory. (A
    worker killed outright cannot do this; no ``preexec_fn`` death signal is set, since Ray
    workers run threads and a ``preexec_fn`` can deadlock the fork there.)"""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate()
    except BaseException:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def elast_command(argv: list[str]) -> str:
    """Run the `elast` command ``argv`` in a process of its own (the same command a user
    runs); a failure raises with its error line."""
    r = run_child([sys.executable, "-m", "elast_cli.main", *argv])
    if r.returncode:
        said = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise RuntimeError(f"elast {' '.join(argv)} failed with status {r.returncode}: {said}")
    return " ".join(argv)


def make_dataset(env: str) -> str:
    return elast_command(["collect", env, "--out", str(DATA_DIR / env), "--quiet"])


def make_bundle(env: str, kind: str, seed: int, threads: int, _dep=None) -> str:
    out = model_dir(env, kind, seed)
    if bundle_sha(out):
        return str(out)
    args = ["train", env, "--data", str(DATA_DIR / env), "--out", str(out), "--seed",
            str(seed), "--threads", str(threads), "--quiet"]
    if kind != "cpc":
        args += ["--encoder", kind]
    return elast_command(args)


def make_companion(env: str, seed: int, kind: str, threads: int, _dep=None) -> str:
    out = model_dir(env, "cpc", seed)
    if kind == "proposal":
        return elast_command(["train-proposal", env, "--data", str(DATA_DIR / env), "--model",
                              str(out), "--seed", str(seed), "--threads", str(threads),
                              "--quiet"])
    return elast_command(["train-baseline", env, "--data", str(DATA_DIR / env), "--model",
                          str(out), "--kind", kind, "--seed", str(seed), "--threads",
                          str(threads), "--quiet"])


def run_chunk(chunk: Chunk, *_deps) -> dict:
    """Evaluate ``chunk`` on its cell's settings (its bundle found from any working
    directory: ``Cell.planning_settings``); the result a chunk file stores, with the
    bundle as the repository-relative path its command line shows."""
    from elast_cli.planning import build_planning, evaluate, single_thread
    single_thread()
    res = evaluate(build_planning(chunk.cell.planning_settings), chunk.count,
                   first_case=chunk.first, progress=False)
    res["model"] = chunk.cell.settings.model
    res["command"] = chunk.command
    res["model_sha256"] = bundle_sha(chunk.cell.model)
    comp = companion_dir(chunk.cell)
    if comp is not None:
        res["companion_sha256"] = bundle_sha(comp)
    res["cell"] = chunk.cell.identity()
    res["host"] = os.uname().nodename
    return res


# --- the driver -------------------------------------------------------------------------
def start_ray(address: str | None, cpus: int | None) -> None:
    """Join ``address``, or start a local instance of ``cpus`` workers (all: None)."""
    import ray
    if ray.is_initialized():
        return
    kw = dict(include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False,
              configure_logging=True)
    if address:
        ray.init(address=address, **kw)
    else:
        ray.init(num_cpus=cpus or os.cpu_count(), **kw)


def submit(work: Work, train_threads: int) -> dict:
    """Submit the work's making of datasets and models and its chunks, each chunk after
    what it needs; {chunk's object ref: chunk}."""
    import ray
    env_vars = WORKER_ENV | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    opts = dict(num_cpus=1, runtime_env={"env_vars": env_vars}, max_retries=0)
    r_data = ray.remote(make_dataset).options(**opts)
    r_train = ray.remote(make_bundle).options(**(opts | {"num_cpus": train_threads}))
    r_base = ray.remote(make_companion).options(**(opts | {"num_cpus": train_threads}))
    r_chunk = ray.remote(run_chunk).options(**opts)
    data_ref = {e: r_data.remote(e) for e in work.datasets}
    train_ref = {b: r_train.remote(*b, train_threads, data_ref.get(b[0])) for b in work.train}
    base_ref = {(e, s, k): r_base.remote(e, s, k, train_threads,
                                         train_ref.get((e, "cpc", s)) or data_ref.get(e))
                for e, s, k in work.baselines}
    pending = {}
    for ch in work.todo:
        c = ch.cell
        deps = [r for r in (train_ref.get((c.env, c.model_kind, c.seed)),
                            base_ref.get((c.env, c.seed, c.baseline))) if r is not None]
        pending[r_chunk.remote(ch, *deps)] = ch
    return pending


def collect(pending: dict, store: GridStore, total: int, progress) -> tuple[int, list, bool]:
    """Store each chunk's result as it finishes, until none is pending or the run is
    interrupted (Ctrl-C, SIGTERM); (chunks stored, [(cell key, error)], interrupted)."""
    import ray
    done, failed, t0 = 0, [], time.perf_counter()

    def _stop(signum, frame):  # SIGTERM behaves like Ctrl-C: stop, keep what is stored
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _stop)
    try:
        while pending:
            # a short timeout keeps the driver responsive to Ctrl-C / SIGTERM
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            if not ready:
                continue
            ch = pending.pop(ready[0])
            try:
                res = ray.get(ready[0])
            except Exception as e:  # a failed chunk is reported, the grid goes on
                failed.append((ch.cell.key, str(e).splitlines()[-1][:300]))
                progress(f"FAILED {ch.cell.key} {ch.path_name}: {failed[-1][1]}")
                continue
            store.save(ch, res)
            done += 1
            progress(f"[{done}/{total} {time.perf_counter() - t0:.0f} s] {ch.cell.key} "
                     f"{ch.path_name}: success {res['success_rate']:.2f}")
    except KeyboardInterrupt:
        progress(f"interrupted: {done} chunks stored in this run, {len(pending)} not finished;"
                 " rerun the same command to resume")
        return done, failed, True
    finally:
        signal.signal(signal.SIGTERM, old)
        if pending:
            # no ray.cancel: a task's reply can race a cancel and abort Ray. Disconnecting
            # stops them: tasks whose owner (this driver) is gone are killed, and a local
            # instance shuts down with it
            ray.shutdown()
    return done, failed, False


def run_grid(cells: list[Cell], store: GridStore, *, cases: int = 100, chunk: int = 25,
             address: str | None = None, cpus: int | None = None, train_threads: int = 1,
             progress=print, dry_run: bool = False) -> dict:
    """Run every missing chunk of ``cells`` (making missing datasets and models first);
    a summary of what there was to do and what was done."""
    work = plan_work(cells, store, cases, chunk)
    summary = work.summary()
    progress(f"grid: {len(cells)} cells, {work.stored} chunks stored, {len(work.todo)} to "
             f"run; train {len(work.train)} models, {len(work.baselines)} baselines; collect "
             f"{len(work.datasets)} datasets")
    if dry_run or not work.todo:
        return summary
    start_ray(address, cpus)
    pending = submit(work, train_threads)
    done, failed, interrupted = collect(pending, store, len(work.todo), progress)
    if interrupted:
        summary["interrupted"] = True
    return summary | {"chunks_done": done, "failed": failed}
