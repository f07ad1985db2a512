"""Training tier: PlaNet (appendix C.4) trains beside a bundle on states' reward labels,
is stored sealed, loads for planning, resumes, and refuses what is not its own."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from tests.training.synthetic import dot_dataset
from training import BundleError
from training.planet import (
    PlaNet,
    PlaNetCfg,
    d_scale_of,
    load_planet,
    planet_dir,
    planet_profile,
    train_planet,
)

pytestmark = pytest.mark.training


def _euclid(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_bundle, dot_data):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("planet") / "b"
    shutil.copytree(tiny_bundle, out, ignore=shutil.ignore_patterns("baselines"))
    states = dot_dataset(30, 8, seed=0).states
    r = train_planet(dot_data, states, _euclid, out, planet_profile("tiny"), progress=False)
    return out, r, states


def test_profiles():
    assert planet_profile("quick").iterations == 3000
    assert planet_profile("paper").iterations == 30000
    assert planet_profile("quick").deter == 200 and planet_profile("quick").stoch == 30
    with pytest.raises(ValueError, match="profile"):
        planet_profile("huge")
    with pytest.raises(ValueError, match="recon_share"):
        PlaNetCfg(recon_share=0.0)


def test_reward_scale_is_the_median_pair_distance():
    states = dot_dataset(10, 4, seed=2).states
    d = d_scale_of(states, _euclid)
    flat = states.reshape(-1, 2)
    rng = np.random.default_rng(0)
    i, j = rng.integers(0, len(flat), (2, 4000))
    assert d == pytest.approx(np.median(_euclid(flat[i], flat[j])))


def test_train_store_and_load(trained, dot_data):
    bundle, r, _ = trained
    out = planet_dir(bundle)
    conf = json.loads((out / "config.json").read_text())
    assert conf["kind"] == "planet" and conf["d_scale"] > 0
    assert not (out / ".work").exists() and (out / "metrics" / "planet.csv").exists()
    assert {"recon", "kl", "reward_mse", "head_reward_mse"} <= set(r.final_metrics)
    world = load_planet(bundle, env_id="synthetic/Dot-v0")
    state = world.observe(world.initial(), None, dot_data.obs[0, 0])
    state = world.observe(state, dot_data.actions[0, 0], dot_data.obs[0, 1])
    img = world.decode(torch.cat(state, -1))
    assert img.shape == (1, 64, 64, 3) and img.dtype == np.uint8
    g = world.goal(dot_data.obs[0, -1])
    assert np.isfinite(world.net.reward(torch.cat(state, -1), g).numpy()).all()


def test_retraining_needs_overwrite_and_a_wrong_states_array_is_refused(trained, dot_data):
    bundle, _, states = trained
    with pytest.raises(FileExistsError, match="overwrite"):
        train_planet(dot_data, states, _euclid, bundle, planet_profile("tiny"),
                     progress=False)
    with pytest.raises(ValueError, match="states"):
        train_planet(dot_data, states[:, :3], _euclid, bundle, planet_profile("tiny"),
                     progress=False, overwrite=True)


def test_an_interrupted_run_resumes(tmp_path, tiny_bundle, dot_data, monkeypatch):
    torch.set_num_threads(1)
    out = tmp_path / "b"
    shutil.copytree(tiny_bundle, out, ignore=shutil.ignore_patterns("baselines"))
    states = dot_dataset(30, 8, seed=0).states
    cfg = PlaNetCfg(**{**planet_profile("tiny").__dict__, "iterations": 20})
    import training.planet as planet_mod
    real_fit = planet_mod.fit

    def interrupted(stage, net, step, iterations, lr, work, **kw):
        real_fit(stage, net, step, 10, lr, work, **kw)  # checkpoints at 10, then "Ctrl-C"
        raise KeyboardInterrupt

    monkeypatch.setattr(planet_mod, "fit", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_planet(dot_data, states, _euclid, out, cfg, progress=False)
    monkeypatch.setattr(planet_mod, "fit", real_fit)
    assert (planet_dir(out) / ".work" / "planet.ckpt").exists()
    assert not (planet_dir(out) / "config.json").exists()
    with pytest.raises(BundleError, match="interrupted"):
        load_planet(out)
    r = train_planet(dot_data, states, _euclid, out, cfg, progress=False)
    assert r.resumed_from == 10 and r.iterations == 20 + cfg.reward_iterations
    load_planet(out)


def test_a_planet_of_another_bundle_is_refused(trained, tmp_path, tiny_ctx_bundle):
    bundle, _, _ = trained
    other = tmp_path / "other"
    shutil.copytree(tiny_ctx_bundle, other, ignore=shutil.ignore_patterns("baselines"))
    shutil.copytree(planet_dir(bundle), planet_dir(other))
    with pytest.raises(BundleError, match="beside another model"):
        load_planet(other)


def test_kl_balancing_and_overshooting_settings_are_checked():
    with pytest.raises(ValueError, match="kl_balance"):
        PlaNetCfg(kl_balance=1.0)
    with pytest.raises(ValueError, match="overshooting"):
        PlaNetCfg(overshooting=-1)


def test_overshooting_compares_each_rollout_with_the_posterior_d_steps_on():
    """A prior that adds the action to the state: from every start t the d-step rollout
    with the data's actions lands exactly on the posterior at t + d, so the overshooting KL
    is zero; shift the actions by one step and it is not."""
    cfg = PlaNetCfg(**{**planet_profile("tiny").__dict__, "overshooting": 5})
    net = PlaNet(cfg, action_dim=1, has_context=False)

    def adding_prior(state, action, sample=False):
        h, s = state
        return (h + action, s + action), s + action, torch.ones_like(s)

    net.prior = adding_prior
    b, seq = 3, 7
    actions = torch.rand(b, seq - 1, 1)
    pos = torch.cat([torch.zeros(b, 1, 1), actions.cumsum(1)], 1)  # the state at each frame
    s = pos.expand(b, seq, cfg.stoch).contiguous()
    h = pos.expand(b, seq, cfg.deter).contiguous()
    qs = torch.ones_like(s)
    assert net._overshooting(h, s, actions, s, qs).item() == pytest.approx(0.0, abs=1e-6)
    shifted = torch.roll(actions, 1, dims=1)
    assert net._overshooting(h, s, shifted, s, qs).item() > 1e-3


def test_balanced_kl_and_overshooting_train_the_prior_from_the_loss(dot_data):
    torch.manual_seed(0)
    cfg = PlaNetCfg(**{**planet_profile("tiny").__dict__, "kl_balance": 0.8,
                       "overshooting": 3, "free_nats": 0.0})
    net = PlaNet(cfg, dot_data.action_dim, has_context=False)
    imgs = torch.from_numpy(dot_data.obs[:2, :4])
    acts = torch.from_numpy(dot_data.actions[:2, :3])
    loss, metrics = net.loss(imgs, acts, None, imgs[:, -1], torch.zeros(2, 4))
    assert np.isfinite(metrics["kl_over"]) and metrics["kl_over"] > 0
    loss.backward()
    assert net.prior_net[0].weight.grad.abs().sum() > 0


def test_the_quality_probe_says_whether_the_prior_uses_the_actions(trained, monkeypatch):
    """examples/baseline_quality.py's action effect: zero for a prior that ignores the
    actions, above zero for the trained one."""
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[2] / "examples" / "baseline_quality.py"
    spec = importlib.util.spec_from_file_location("baseline_quality", path)
    bq = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bq)
    bundle, _, _ = trained
    world = load_planet(bundle, env_id="synthetic/Dot-v0")
    ds = dot_dataset(12, 8, seed=4)
    q, _ = bq.planet_quality(world, ds, _euclid, lambda e: None, warm=3, horizon=4, n=6)
    assert q["action_effect_mse"] > 0 and q["horizon"] == 4
    real_prior = world.net.prior
    monkeypatch.setattr(world.net, "prior",
                        lambda state, action, sample=False: real_prior(
                            state, torch.zeros_like(action), sample))
    q0, _ = bq.planet_quality(world, ds, _euclid, lambda e: None, warm=3, horizon=4, n=6)
    assert q0["action_effect_mse"] == 0.0
