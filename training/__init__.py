"""PyTorch side of ELAST: the CPC encoder, dynamics ensemble, NCE density and policy.

Quick start::

    from training import load_bundle, load_goal_policy, train, profile, as_training_data
    model = load_bundle("models/BlockS")           # a LatentModel for the planner
    model = load_shipped("BlockS")                  # the same: the shipped model of an env
    z = model.encode(images)                        # (B, 64, 64, 3) uint8 -> (B, 16)
    gcbc = load_goal_policy("models/BlockS", "gcbc")  # a baseline stored beside it
    a = gcbc.act(z, model.encode(goal_images))      # (B, A), clipped to the bounds

Never imports ``elast_ompl`` or ``ompl``; ``TrainedLatentModel`` satisfies the planner's
protocol structurally. The names below load on first use (PEP 562), so ``training.paths``
(the repository's directories) imports without torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "BundleError": "training.bundle", "load_bundle": "training.bundle",
    "load_shipped": "training.bundle",
    "TrainCfg": "training.config", "profile": "training.config",
    "GCBCCfg": "training.config", "VisualGCBCCfg": "training.config",
    "baseline_profile": "training.config",
    "TrainingData": "training.data", "as_training_data": "training.data",
    "BaselineResult": "training.gcbc", "LatentGoalPolicy": "training.gcbc",
    "VisualGoalPolicy": "training.gcbc", "load_goal_policy": "training.gcbc",
    "train_gcbc": "training.gcbc", "train_visual_gcbc": "training.gcbc",
    "TrainResult": "training.pipeline", "train": "training.pipeline",
    "ModelCalibration": "training.runtime", "TrainedLatentModel": "training.runtime",
}

__all__ = ["BundleError", "load_bundle", "load_shipped", "TrainCfg", "profile", "TrainingData",
           "as_training_data", "TrainResult", "train", "ModelCalibration",
           "TrainedLatentModel", "GCBCCfg", "VisualGCBCCfg", "baseline_profile",
           "BaselineResult", "train_gcbc", "train_visual_gcbc", "load_goal_policy",
           "LatentGoalPolicy", "VisualGoalPolicy"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'training' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # for type checkers and IDEs: the same names, eagerly
    # ruff: noqa: F401
    from training.bundle import BundleError, load_bundle, load_shipped
    from training.config import GCBCCfg, TrainCfg, VisualGCBCCfg, baseline_profile, profile
    from training.data import TrainingData, as_training_data
    from training.gcbc import (
        BaselineResult,
        LatentGoalPolicy,
        VisualGoalPolicy,
        load_goal_policy,
        train_gcbc,
        train_visual_gcbc,
    )
    from training.pipeline import TrainResult, train
    from training.runtime import ModelCalibration, TrainedLatentModel
