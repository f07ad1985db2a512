"""ELAST's expansion actions: uniform (the paper's) against a learned proposal on a problem
whose only useful actions are a thin set (the shape of a grasp)."""

import numpy as np
import pytest

from elast_ompl import ElastCfg, ElastSearch, plan
from elast_ompl.planner.actions import ProposalControls, proposal_of
from elast_ompl.testing import BandProposal, FakeLatentModel, ThinActionModel


@pytest.fixture(scope="module")
def thin():
    m = ThinActionModel()
    m.action_proposal = BandProposal(m)
    return m


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learned_proposals_find_the_goal_where_uniform_does_not(thin, seed):
    zs, zg = thin.query()
    uniform = plan(thin, zs, zg, ElastCfg(n_iter=1500, seed=seed))
    learned = plan(thin, zs, zg, ElastCfg(n_iter=1500, seed=seed, action_sampler="learned"))
    goal = plan(thin, zs, zg, ElastCfg(n_iter=1500, seed=seed, action_sampler="learned_goal"))
    assert not uniform.exact and uniform.goal_distance > 0.5
    assert learned.exact and goal.exact
    # the executed plan moves: every propagated action grips
    assert thin.gripping(learned.actions).all()


def test_all_uniform_mix_is_uniform_again(thin):
    """proposal_uniform_fraction = 1 never asks the proposal: as hopeless as uniform."""
    zs, zg = thin.query()
    r = plan(thin, zs, zg, ElastCfg(n_iter=1500, action_sampler="learned",
                                    proposal_uniform_fraction=1.0))
    assert not r.exact


def test_controls_keep_the_fraction_and_the_bounds_and_invert(thin):
    rng = np.random.default_rng(0)
    z = thin.embed(np.zeros((4000, 2)))
    c = ProposalControls(thin.action_proposal, -np.ones(3), np.ones(3), 0.25)
    assert c.dim == 7
    a = c.actions(z, rng.random((4000, 7)))
    assert a.shape == (4000, 3) and a.dtype == np.float32
    assert (a >= -1).all() and (a <= 1).all()
    # uniform draws grip 5 % of the time, proposal draws always
    frac = thin.gripping(a).mean()
    assert abs(frac - (0.75 + 0.25 * 0.05)) < 0.03
    # a path's actions written as controls map back to themselves: through the uniform
    # branch, and without one through the proposal's inverse
    for f in (0.25, 0.0):
        c = ProposalControls(thin.action_proposal, -np.ones(3), np.ones(3), f)
        acts = c.actions(z[:500], rng.random((500, 7)))
        np.testing.assert_allclose(c.actions(z[:500], c.noise(z[:500], acts)), acts, atol=1e-6)


def test_a_model_without_a_proposal_says_how_to_get_one():
    m = FakeLatentModel()
    assert proposal_of(m, "uniform") is None
    z = m.embed(np.array([[-0.8, -0.8]]))[0]
    with pytest.raises(ValueError, match="elast train-proposal"):
        ElastSearch(m, z, z + 0.1, ElastCfg(action_sampler="learned"))

    class StateOnly:
        goal_conditioned = False

        def transform(self, z, noise, z_goal=None):
            raise AssertionError

    m.action_proposal = StateOnly()
    assert proposal_of(m, "learned") is m.action_proposal
    with pytest.raises(ValueError, match="use 'learned'"):
        proposal_of(m, "learned_goal")


def test_a_zero_uniform_fraction_needs_an_invertible_proposal():
    """With no uniform branch a path's actions can only be written as controls through the
    proposal's inverse: a proposal without one is refused when the controls are built."""
    class NoInverse:
        goal_conditioned = False

        def transform(self, z, noise, z_goal=None):
            return np.zeros((len(z), 2), np.float32)

    ProposalControls(NoInverse(), -np.ones(2), np.ones(2), 0.1)
    with pytest.raises(ValueError, match="inverse"):
        ProposalControls(NoInverse(), -np.ones(2), np.ones(2), 0.0)


@pytest.mark.parametrize("bad", [dict(action_sampler="gaussian"),
                                 dict(proposal_uniform_fraction=1.5),
                                 dict(proposal_uniform_fraction=-0.1)])
def test_cfg_refuses_bad_sampler_settings(bad):
    with pytest.raises(ValueError, match="invalid ElastCfg"):
        ElastCfg(**bad)
