"""The paper's baselines (appendix C), as MPC controllers (``elast_ompl.mpc.Controller``).

CPC-CEM and CPC-Collocation plan with the same model as ELAST (numpy only, any
LatentModel); CPC-GCBC and visual GCBC wrap a goal-conditioned policy trained by
``training.train_gcbc`` / ``training.train_visual_gcbc``; PlaNet and LatCo
(``elast_ompl.baselines.planet``, torch) plan on ``training.planet``'s model, HTM
(``elast_ompl.baselines.htm``) with ``training.htm``'s memory::

    from elast_ompl import MPCCfg, run_episode
    from elast_ompl.baselines import CEMController
    episode = run_episode(env, model, goal_image, MPCCfg(n_max=100), planner=CEMController())

OMPL's stock control planners (rrt, est, kpiece1) are in ``elast_ompl.plan_with``.
"""

from elast_ompl.baselines.cem import CEMCfg, cem_plan
from elast_ompl.baselines.collocation import CollocationCfg, collocation_plan
from elast_ompl.baselines.controllers import (
    CEMController,
    CollocationController,
    GoalPolicy,
    GoalPolicyController,
)
from elast_ompl.baselines.rollout import predict_mean_vjp, rollout_mean

__all__ = ["CEMCfg", "cem_plan", "CollocationCfg", "collocation_plan", "CEMController",
           "CollocationController", "GoalPolicy", "GoalPolicyController",
           "rollout_mean", "predict_mean_vjp", "BASELINE_NAMES"]

#: baseline names usable as ``--planner`` beside ELAST and the stock planners
BASELINE_NAMES = ("cem", "collocation", "gcbc", "visual_gcbc", "planet", "latco", "htm")
