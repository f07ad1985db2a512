"""Held controls under OMPL: the stock planners hold a control for min..max model steps
(OMPL's control duration), get ELAST's budget in model steps, and return step-by-step paths;
ELAST's ob.Planner returns its held paths step by step too."""

import numpy as np
import pytest

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.result import REPLAY_ATOL
from elast_ompl.problem import build_problem, plan_with, stock_budget
from elast_ompl.testing import SlowStartModel


@pytest.fixture(scope="module")
def slow():
    return SlowStartModel()


def test_the_stock_budget_is_elast_s_model_steps():
    assert stock_budget(ElastCfg(n_iter=1000)) == 1000
    assert stock_budget(ElastCfg(n_iter=1000, min_duration=2, max_duration=5)) == 3500


@pytest.mark.parametrize("name", ["rrt", "kpiece1"])
def test_stock_planners_hold_controls_and_return_every_step(slow, name):
    cfg = ElastCfg(n_iter=3000, min_duration=3, max_duration=3)
    res = plan_with(name, slow, *slow.query(), cfg, reseed_ompl=True)
    assert res.solved, res.summary()
    assert res.latents.shape == (len(res.actions) + 1, slow.latent_dim)
    # interpolated: each state is one model step from the one before
    assert np.all(res.replay_error < REPLAY_ATOL)
    assert res.n_iter_done <= stock_budget(cfg) + cfg.max_duration
    with build_problem(slow, *slow.query(), cfg) as prob:
        assert (prob.si.getMinControlDuration(), prob.si.getMaxControlDuration()) == (3, 3)


def test_elast_under_simple_setup_returns_the_held_path_step_by_step(slow):
    cfg = ElastCfg(n_iter=1500, min_duration=3, max_duration=3)
    with build_problem(slow, *slow.query(), cfg, planner="elast") as prob:
        res = prob.solve()
        path = prob.ss.getSolutionPath()
        assert res.exact
        assert path.getStateCount() == len(res.latents)
        assert path.getControlCount() == len(res.actions)
        assert all(path.getControlDuration(i) == 1.0 for i in range(path.getControlCount()))
