"""The learned action proposal under OMPL: the stock planners draw their controls from it
(the control space becomes its noise box), ELAST writes its paths in it, and a thin set of
useful actions is found by both where uniform controls miss it."""

import numpy as np
import pytest

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.result import REPLAY_ATOL
from elast_ompl.problem import build_problem, plan_with
from elast_ompl.spaces import path_to_arrays
from elast_ompl.testing import BandProposal, ThinActionModel


@pytest.fixture(scope="module")
def thin():
    m = ThinActionModel()
    m.action_proposal = BandProposal(m)
    return m


@pytest.mark.parametrize("name", ["rrt", "est", "kpiece1"])
def test_stock_planners_use_the_proposal(thin, name):
    """Within the same budget of 1500 propagations each planner reaches the goal with the
    proposal's controls and not with uniform ones."""
    zs, zg = thin.query()
    uni = plan_with(name, thin, zs, zg, ElastCfg(n_iter=1500), reseed_ompl=True)
    learned = plan_with(name, thin, zs, zg, ElastCfg(n_iter=1500, action_sampler="learned"),
                        reseed_ompl=True)
    assert learned.exact, learned.summary()
    assert not uni.exact
    # the result's actions are real actions (mapped from the noise controls): replaying
    # them gives the path (OMPL keeps edges that did not move, so not every one grips)
    assert learned.actions.shape[1] == 3 and thin.gripping(learned.actions).mean() > 0.5
    assert np.all(learned.replay_error < REPLAY_ATOL)


def test_elast_writes_its_path_in_the_noise_controls(thin):
    zs, zg = thin.query()
    cfg = ElastCfg(n_iter=1500, action_sampler="learned")
    with build_problem(thin, zs, zg, cfg, planner="elast") as prob:
        res = prob.solve()
        assert res.exact
        assert prob.cspace.getDimension() == 7
        lat, noise, _ = path_to_arrays(prob.ss.getSolutionPath(), 16, 7)
        assert (noise >= 0).all() and (noise <= 1).all()
        np.testing.assert_allclose(prob.controls.actions(lat[:-1], noise), res.actions,
                                   atol=1e-6)


def test_uniform_problems_keep_the_action_space(thin):
    zs, zg = thin.query()
    with build_problem(thin, zs, zg, ElastCfg(n_iter=100)) as prob:
        assert prob.controls is None and prob.cspace.getDimension() == 3
