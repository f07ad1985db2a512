"""One generic fit loop: progress bar, per-step CSV metrics, atomic checkpoints, resume."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm.auto import tqdm

__all__ = ["FitResult", "fit", "atomic_torch_save", "prepare_work_dir", "torch_threads"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FitResult:
    stage: str
    iterations: int
    resumed_from: int
    #: training seconds of this stage over every run, interrupted ones included
    seconds: float
    final_metrics: dict
    #: of ``seconds``, those spent by earlier, interrupted runs
    earlier_seconds: float = 0.0


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block with torch's intra-op thread count set to ``threads`` and restore the
    previous count afterwards; None or 0 leaves it as it is. The training functions take
    their ``threads`` argument through this, so they leave the process as they found it."""
    if not threads:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def atomic_torch_save(obj, path: Path) -> None:
    """Write to a temporary name, then rename: an interrupted save never leaves a file
    that reads as complete."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def prepare_work_dir(work: Path, stamp: dict, overwrite: bool,
                     normalise: Callable[[dict], dict] | None = None,
                     resume_same: bool = False) -> None:
    """Create ``work`` for a resumable run identified by ``stamp`` (its config, data...).

    An interrupted run with the same stamp is resumed; one with another stamp is refused
    unless ``overwrite``, which starts over. ``normalise`` maps a stored stamp to the current
    form first (a run interrupted before a config field was added stores no value for it:
    the field's default is what it ran with). With ``resume_same``, ``overwrite`` wipes only
    a run of another stamp and resumes one of the same (an interrupted ``--overwrite`` run,
    rerun as it was).
    """
    work = Path(work)
    path = work / "train_cfg.json"

    def same() -> bool:
        stored = json.loads(path.read_text())
        if normalise is not None:
            try:
                stored = json.loads(json.dumps(normalise(stored)))
            except (KeyError, TypeError, ValueError):
                pass  # not a stamp of this kind: compared as it is, and refused
        return stored == json.loads(json.dumps(stamp))

    if path.exists() and overwrite and resume_same and same():
        overwrite = False
    if path.exists() and not overwrite:
        if not same():
            raise RuntimeError(
                f"{work} holds an interrupted training run with another config or dataset; "
                "rerun with the same arguments to resume it, or pass --overwrite to start over")
    elif path.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(stamp, indent=1))
    os.replace(tmp, path)


def fit(stage: str, module: torch.nn.Module, step: Callable[[int], tuple], iterations: int,
        lr: float, work_dir: Path, *, checkpoint_every: int = 500, progress: bool = True,
        log_every: int = 10, grad_clip: float | None = None, eps: float = 1e-8) -> FitResult:
    """Train ``module`` with Adam for ``iterations`` steps of ``step(it) -> (loss, metrics)``.

    Checkpoints (module, optimiser, iteration, RNG states) go to ``work_dir/<stage>.ckpt``;
    a second call with the same arguments resumes from there. Metrics go to
    ``work_dir/<stage>.csv``. A non-finite loss stops training with a clear error.
    ``grad_clip``: clip the gradient's norm to it (None: no clipping); ``eps``: Adam's.
    """
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    ckpt, csv_path = work_dir / f"{stage}.ckpt", work_dir / f"{stage}.csv"
    opt = torch.optim.Adam(module.parameters(), lr=lr, eps=eps)
    start, earlier, resumed_metrics = 0, 0.0, {}
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        earlier = float(state.get("seconds", 0.0))
        resumed_metrics = dict(state.get("metrics", {}))
        module.load_state_dict(state["module"])
        opt.load_state_dict(state["opt"])
        torch.set_rng_state(state["torch_rng"])
        start = int(state["it"])
        log.info("%s: resuming at iteration %d of %d", stage, start, iterations)
    elif csv_path.exists():
        csv_path.unlink()  # a log without a checkpoint belongs to an abandoned run

    def save(it: int) -> None:
        atomic_torch_save({"module": module.state_dict(), "opt": opt.state_dict(),
                           "torch_rng": torch.get_rng_state(), "it": it,
                           "seconds": earlier + time.perf_counter() - t0,
                           "metrics": metrics}, ckpt)

    # a stage resumed after its last iteration keeps the metrics it finished with
    t0, metrics = time.perf_counter(), resumed_metrics
    module.train()
    fh = open(csv_path, "a", newline="")
    writer = None
    try:
        bar = tqdm(range(start, iterations), desc=stage, disable=not progress,
                   initial=start, total=iterations, mininterval=1.0)
        for it in bar:
            loss, metrics = step(it)
            if not math.isfinite(loss.item()):
                raise FloatingPointError(
                    f"{stage}: loss became {loss.item()} at iteration {it}; lower the "
                    f"learning rate ({lr}) or check the data for NaNs")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(module.parameters(), grad_clip)
            opt.step()
            if it % log_every == 0 or it == iterations - 1:
                row = {"it": it, "loss": round(loss.item(), 6),
                       **{k: round(v, 6) for k, v in metrics.items()}}
                if writer is None:
                    writer = csv.DictWriter(fh, fieldnames=list(row))
                    if fh.tell() == 0:
                        writer.writeheader()
                writer.writerow(row)
                bar.set_postfix({k: f"{v:.3g}" for k, v in list(row.items())[1:4]})
            if (it + 1) % checkpoint_every == 0:
                fh.flush()
                save(it + 1)
        save(iterations)
    finally:
        fh.close()
    module.eval()
    return FitResult(stage, iterations, start, earlier + time.perf_counter() - t0, metrics,
                     earlier)
