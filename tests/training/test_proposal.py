"""Training tier: the learned action proposal trains beside a bundle, loads with it, samples
inside the bounds, refuses what is not its own, and learns a thin set of useful actions."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest
import torch

from elast_ompl import ElastCfg, plan
from elast_ompl.testing import ThinActionModel
from training import load_bundle
from training.config import ProposalCfg, proposal_profile
from training.proposal import MixtureProposal, ProposalNets, proposal_dir, train_proposal
from training.runtime import NumpyMLP

pytestmark = pytest.mark.training


@pytest.fixture(scope="module")
def with_proposal(tmp_path_factory, tiny_bundle, dot_data):
    out = tmp_path_factory.mktemp("prop") / "b"
    shutil.copytree(tiny_bundle, out, ignore=shutil.ignore_patterns("baselines", "proposal"))
    torch.set_num_threads(1)
    r = train_proposal(dot_data, out, proposal_profile("tiny"), progress=False)
    return out, r


def test_trains_beside_the_bundle_and_loads_with_it(with_proposal, dot_data):
    out, r = with_proposal
    conf = json.loads((proposal_dir(out) / "config.json").read_text())
    assert conf["format"] == "elast-proposal/1" and conf["files_sha256"]["weights.pt"]
    assert set(r.final_metrics) >= {"nll_state", "nll_goal"}
    model = load_bundle(out)
    prop = model.action_proposal
    assert prop is not None and prop.goal_conditioned
    z = model.encode(dot_data.obs[:4, 0])
    rng = np.random.default_rng(0)
    for goal in (None, z[0]):
        a = prop.sample(np.repeat(z, 500, 0), rng, goal)
        assert a.shape == (2000, model.action_dim) and a.dtype == np.float32
        assert (a >= model.action_low).all() and (a <= model.action_high).all()
    # the planner draws from it
    r = plan(model, z[0], z[1], ElastCfg(n_iter=200, action_sampler="learned_goal"))
    assert r.n_iter_done == 200 or r.exact


def test_a_bundle_without_one_plans_uniform_and_says_how_to_get_one(tiny_bundle, dot_data):
    model = load_bundle(tiny_bundle)
    assert model.action_proposal is None
    z = model.encode(dot_data.obs[:2, 0])
    plan(model, z[0], z[1], ElastCfg(n_iter=64))
    with pytest.raises(ValueError, match="elast train-proposal"):
        plan(model, z[0], z[1], ElastCfg(n_iter=64, action_sampler="learned"))


def test_a_tampered_or_foreign_proposal_is_refused_not_the_model(with_proposal, tmp_path,
                                                                 dot_data, caplog):
    out, _ = with_proposal
    bad = tmp_path / "b"
    shutil.copytree(out, bad)
    w = proposal_dir(bad) / "weights.pt"
    w.write_bytes(w.read_bytes()[:-8] + b"\0" * 8)
    with caplog.at_level(logging.WARNING):
        model = load_bundle(bad)
    assert model.action_proposal is None and "checksum" in caplog.text
    # the reason survives the model's copies (bind_context, single_member)
    assert "checksum" in model.single_member(0).action_proposal_error
    z = model.encode(dot_data.obs[:2, 0])
    with pytest.raises(ValueError, match="did not load"):
        plan(model, z[0], z[1], ElastCfg(n_iter=64, action_sampler="learned"))
    with pytest.raises(FileExistsError, match="--overwrite"):
        train_proposal(dot_data, out, proposal_profile("tiny"), progress=False)


def test_the_mixture_learns_a_thin_set_of_useful_actions():
    """Fitted on the data policy's actions of ThinActionModel (the grip held in a band 5 %
    of its range), the proposal grips and ELAST finds the goal that uniform actions miss."""
    torch.manual_seed(0)
    m = ThinActionModel()
    rng = np.random.default_rng(0)
    p = m.world.sample_free(rng, 4000)
    z = torch.from_numpy(m.embed(p))
    a = m.data_actions(rng, 4000)
    u = torch.from_numpy(a)  # the action box is [-1, 1]^3 already
    cfg = ProposalCfg(iterations=1500)
    nets = ProposalNets(m.latent_dim, 3, 0, cfg)
    opt = torch.optim.Adam(nets.parameters(), lr=cfg.lr)
    for _ in range(cfg.iterations):
        i = torch.randint(0, 4000, (cfg.batch_size,))
        j = torch.randint(0, 4000, (cfg.batch_size,))
        loss, _ = nets.loss(z[i], z[j], u[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
    prop = MixtureProposal(NumpyMLP(nets.state.net.numpy_layers()),
                           NumpyMLP(nets.goal.net.numpy_layers()), cfg.components,
                           m.action_low, m.action_high, cfg.min_log_std)
    s = prop.sample(m.embed(np.zeros((2000, 2))), np.random.default_rng(1))
    assert (np.abs(s) <= 1).all()
    assert m.gripping(s).mean() > 0.8
    # its density prefers the data's actions to uniform ones
    zz = m.embed(p[:500])
    off = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
    assert prop.log_prob(zz, a[:500]).mean() > prop.log_prob(zz, off).mean() + 1.0
    m.action_proposal = prop
    zs, zg = m.query()
    for seed in (0, 1):
        assert not plan(m, zs, zg, ElastCfg(n_iter=2500, seed=seed)).exact
        assert plan(m, zs, zg, ElastCfg(n_iter=2500, seed=seed, action_sampler="learned")).exact


def test_a_context_models_proposal_counts_before_its_context_is_bound(
        tmp_path, tiny_ctx_bundle, dot_ctx_data):
    """A parameterised task's proposal reads the context vector, so it is drawable only once
    a context is bound; the check made when a model loads (``check_proposal``, before any
    episode) must still find it there. (It did not: BlockParam's learned-proposal grid cells
    were refused with "this one has none".)"""
    from elast_ompl.planner.actions import check_proposal, proposal_of
    out = tmp_path / "b"
    shutil.copytree(tiny_ctx_bundle, out, ignore=shutil.ignore_patterns("baselines", "proposal"))
    torch.set_num_threads(1)
    train_proposal(dot_ctx_data, out, proposal_profile("tiny"), progress=False)
    model = load_bundle(out)
    assert model.action_proposal is None and model.stored_action_proposal is not None
    check_proposal(model, "learned_goal")  # no refusal
    with pytest.raises(ValueError, match="bind_context"):
        proposal_of(model, "learned")
    bound = model.bind_context(dot_ctx_data.context_images[0])
    assert proposal_of(bound, "learned_goal") is bound.action_proposal
    bare = load_bundle(tiny_ctx_bundle)
    with pytest.raises(ValueError, match="elast train-proposal"):
        check_proposal(bare, "learned")
