"""PyTorch side of ELAST: the CPC encoder, dynamics ensemble, NCE density and policy.

Quick start::

    from training import load_bundle, load_goal_policy, train, profile, as_training_data
    model = load_bundle("models/BlockS")           # a LatentModel for the planner
    model = load_shipped("BlockS")                  # the same: the shipped model of an env
    z = model.encode(images)                        # (B, 64, 64, 3) uint8 -> (B, 16)
    gcbc = load_goal_policy("models/BlockS", "gcbc")  # a baseline stored beside it
    a = gcbc.act(z, model.encode(goal_images))      # (B, A), clipped to the bounds

Never imports ``elast_ompl`` or ``ompl``; ``TrainedLatentModel`` satisfies the planner's
protocol structurally.
"""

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

__all__ = ["BundleError", "load_bundle", "load_shipped", "TrainCfg", "profile", "TrainingData",
           "as_training_data", "TrainResult", "train", "ModelCalibration",
           "TrainedLatentModel", "GCBCCfg", "VisualGCBCCfg", "baseline_profile",
           "BaselineResult", "train_gcbc", "train_visual_gcbc", "load_goal_policy",
           "LatentGoalPolicy", "VisualGoalPolicy"]
