"""Training tier: the GCBC baselines (appendix C.3, C.7) train beside a bundle, load, act,
resume, refuse what is not theirs, and the latent one predicts held-out actions."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil

import numpy as np
import pytest
import torch

import training.gcbc as gcbc
from training import (
    BundleError,
    GCBCCfg,
    VisualGCBCCfg,
    baseline_profile,
    load_bundle,
    load_goal_policy,
    profile,
    train_gcbc,
    train_visual_gcbc,
)

pytestmark = pytest.mark.training

TRAINERS = {"gcbc": train_gcbc, "visual_gcbc": train_visual_gcbc}


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    torch.set_num_threads(1)  # before the module's fixtures train: resumed == whole, bitwise


def _copy(bundle, tmp_path, name="b"):
    out = tmp_path / name
    shutil.copytree(bundle, out, ignore=shutil.ignore_patterns("baselines"))
    return out


def _train_both(data, bundle):
    return {k: f(data, bundle, baseline_profile("tiny", k), progress=False)
            for k, f in TRAINERS.items()}


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_bundle, dot_data):
    """A copy of the tiny bundle with both baselines (tiny profile, seed 0)."""
    bundle = _copy(tiny_bundle, tmp_path_factory.mktemp("gcbc"))
    return bundle, _train_both(dot_data, bundle)


def _latents_and_images(bundle, data, n=6):
    model = load_bundle(bundle)
    imgs, goals = data.obs[:n, 0], data.obs[:n, -1]
    return model.encode(imgs), model.encode(goals), imgs, goals


def test_profiles_follow_the_training_budgets():
    for name in ("quick", "paper", "tiny"):
        p = profile(name)
        g, v = baseline_profile(name, "gcbc"), baseline_profile(name, "visual_gcbc")
        assert isinstance(g, GCBCCfg) and isinstance(v, VisualGCBCCfg)
        assert (g.iterations, g.lr) == (p.policy.iterations, p.policy.lr)
        assert (v.iterations, v.batch_size) == (p.encoder.iterations, p.encoder.batch_size)
        assert g.hidden == (64, 64, 64, 64)
    assert baseline_profile("quick", "gcbc").iterations == 20000
    assert baseline_profile("quick", "visual_gcbc").iterations == 1500
    with pytest.raises(ValueError, match="kind"):
        baseline_profile("quick", "bc")


def test_train_store_and_load(trained, dot_data):
    bundle, results = trained
    parent_sha = json.loads((bundle / "config.json").read_text())["weights_sha256"]
    for kind, r in results.items():
        out = bundle / "baselines" / kind
        assert r.out_dir == out and r.kind == kind and r.resumed_from == 0
        conf = json.loads((out / "config.json").read_text())
        assert conf["format"] == "elast-baseline/1" and conf["kind"] == kind
        assert conf["parent_weights_sha256"] == parent_sha and conf["seed"] == 0
        assert conf["env_id"] == "synthetic/Dot-v0"
        assert (out / "metrics" / f"{kind}.csv").exists() and not (out / ".work").exists()
    z, zg, imgs, goals = _latents_and_images(bundle, dot_data)
    lat = load_goal_policy(bundle, "gcbc", env_id="Dot")
    vis = load_goal_policy(bundle, "visual_gcbc")
    assert (lat.kind, vis.kind) == ("gcbc", "visual_gcbc")
    for pi, a in [(lat, lat.act(z, zg)), (vis, vis.act(imgs, goals))]:
        assert pi.action_dim == 2 and not pi.has_context
        assert a.shape == (6, 2) and a.dtype == np.float32
        assert np.all(np.abs(a) <= 1)
    np.testing.assert_array_equal(lat.act(z, zg), load_goal_policy(bundle, "gcbc").act(z, zg))
    with pytest.raises(FileExistsError, match="--overwrite"):
        train_gcbc(dot_data, bundle, baseline_profile("tiny", "gcbc"), progress=False)


def test_outputs_are_clipped_and_checked(trained, dot_data):
    bundle, _ = trained
    z, zg, imgs, goals = _latents_and_images(bundle, dot_data)
    lat = load_goal_policy(bundle, "gcbc")
    w, b = lat._net.layers[-1]
    w *= 1e4
    a = lat.act(z, zg)
    assert np.all(np.abs(a) <= 1) and np.any(np.abs(a) == 1)
    vis = load_goal_policy(bundle, "visual_gcbc")
    with torch.no_grad():
        vis._net.net.head.net[-1].weight.mul_(1e4)
    a = vis.act(imgs, goals)
    assert np.all(np.abs(a) <= 1) and np.any(np.abs(a) == 1)
    with pytest.raises(ValueError, match=r"goal_images must be uint8"):
        vis.act(imgs, goals.astype(np.float32))
    with pytest.raises(ValueError, match=r"images\[None\]"):
        vis.act(imgs[0], goals[0])
    with pytest.raises(ValueError, match=r"z_goal must have shape \(B, 16\)"):
        lat.act(z, zg[:, :8])
    with pytest.raises(BundleError, match="takes no context"):
        lat.act(z, zg, np.zeros((6, 16), np.float32))
    with pytest.raises(BundleError, match="takes no context"):
        vis.act(imgs, goals, imgs)
    w[:] = np.nan
    with pytest.raises(FloatingPointError, match="corrupt"):
        lat.act(z, zg)


def test_missing_corrupt_and_foreign_baselines_refused(trained, tmp_path):
    bundle, _ = trained
    bare = _copy(bundle, tmp_path, "bare")
    command = f"`elast train-baseline Dot --data data/Dot --model {bare} --kind visual_gcbc`"
    with pytest.raises(BundleError, match=re.escape(command)):
        load_goal_policy(bare, "visual_gcbc")
    with pytest.raises(BundleError, match="not for elast/BlockS-v0"):
        load_goal_policy(bundle, "gcbc", env_id="elast/BlockS-v0")
    bad = tmp_path / "bad"
    shutil.copytree(bundle, bad)
    with open(bad / "baselines" / "gcbc" / "weights.pt", "ab") as f:
        f.write(b"x")
    with pytest.raises(BundleError, match="checksum"):
        load_goal_policy(bad, "gcbc")


def test_baseline_of_another_encoder_refused(trained, tmp_path):
    """The bundle was retrained (here: its encoder perturbed) after the baselines were."""
    bundle, _ = trained
    other = tmp_path / "other"
    shutil.copytree(bundle, other)
    state = torch.load(other / "weights.pt", weights_only=True)
    for v in state["encoder"].values():
        v.add_(0.01)
    torch.save(state, other / "weights.pt")
    conf = json.loads((other / "config.json").read_text())
    from training.bundle import BUNDLE_FILES, seal_config, sha256_file
    conf["weights_sha256"] = sha256_file(other / "weights.pt")
    (other / "config.json").write_text(json.dumps(seal_config(other, conf, BUNDLE_FILES)))
    load_bundle(other)  # a valid bundle (as a retrain writes it) ...
    for kind in TRAINERS:
        with pytest.raises(BundleError, match="trained beside another model"):
            load_goal_policy(other, kind)  # ... but not the one its baselines were trained on


def test_interrupted_training_resumes(trained, tiny_bundle, dot_data, tmp_path, monkeypatch):
    bundle = _copy(tiny_bundle, tmp_path)
    cfg = baseline_profile("tiny", "gcbc")
    real_fit = gcbc.fit

    def interrupted_fit(stage, module, step, *a, **kw):
        def failing_step(it):
            if it == cfg.iterations // 2:
                raise KeyboardInterrupt
            return step(it)
        return real_fit(stage, module, failing_step, *a, **{**kw, "checkpoint_every": 50})
    monkeypatch.setattr(gcbc, "fit", interrupted_fit)
    with pytest.raises(KeyboardInterrupt):
        train_gcbc(dot_data, bundle, cfg, progress=False)
    with pytest.raises(BundleError, match="interrupted"):
        load_goal_policy(bundle, "gcbc")
    with pytest.raises(RuntimeError, match="another config"):
        train_gcbc(dot_data, bundle, cfg, seed=3, progress=False)
    monkeypatch.setattr(gcbc, "fit", real_fit)
    r = train_gcbc(dot_data, bundle, cfg, progress=False)
    assert r.resumed_from == 100 and r.iterations == cfg.iterations
    resumed = load_goal_policy(bundle, "gcbc")._net.layers
    whole = load_goal_policy(trained[0], "gcbc")._net.layers  # the same run, uninterrupted
    for (w0, b0), (w1, b1) in zip(whole, resumed):
        np.testing.assert_array_equal(w0, w1)
        np.testing.assert_array_equal(b0, b1)


def test_baselines_survive_a_retrain_that_reuses_the_representation(tiny_ctx_bundle,
                                                                     dot_ctx_data, tmp_path):
    """`elast train --reuse-representation B --out B --overwrite` keeps B's encoder and
    context AE, so B's baselines still read their latents and stay valid."""
    from training import profile, train
    bundle = _copy(tiny_ctx_bundle, tmp_path)
    _train_both(dot_ctx_data, bundle)
    cfg = dataclasses.replace(profile("tiny", use_context=True), context_glimpse=4)
    old_sha = json.loads((bundle / "config.json").read_text())["weights_sha256"]
    train(dot_ctx_data, bundle, cfg, progress=False, overwrite=True,
          reuse_representation=bundle)
    conf = json.loads((bundle / "config.json").read_text())
    assert conf["weights_sha256"] != old_sha and conf["same_representation_as"] == [old_sha]
    for kind in TRAINERS:
        load_goal_policy(bundle, kind)  # accepted


def test_context_baselines(tiny_ctx_bundle, dot_ctx_data, tmp_path):
    bundle = _copy(tiny_ctx_bundle, tmp_path)
    _train_both(dot_ctx_data, bundle)
    model = load_bundle(bundle)
    assert model.context_vector is None
    bound = [model.bind_context(img) for img in dot_ctx_data.context_images[:2]]
    c = [np.repeat(b.context_vector[None], 4, 0) for b in bound]
    assert c[0].shape == (4, 16) and c[0].dtype == np.float32
    frames = dot_ctx_data.obs[:4, 0]
    z, zg = bound[0].encode(frames), bound[0].encode(dot_ctx_data.obs[:4, -1])
    lat, vis = load_goal_policy(bundle, "gcbc"), load_goal_policy(bundle, "visual_gcbc")
    assert lat.has_context and vis.has_context
    assert lat.act(z, zg, c[0]).shape == (4, 2)
    assert not np.allclose(lat.act(z, zg, c[0]), lat.act(z, zg, c[1]))  # c is an input
    ctx = dot_ctx_data.context_images[[0] * 4]
    assert vis.act(frames, frames, ctx).shape == (4, 2)
    with pytest.raises(BundleError, match="conditioned on the context"):
        lat.act(z, zg)
    with pytest.raises(BundleError, match="conditioned on the context"):
        vis.act(frames, frames)
    no_ctx = dataclasses.replace(dot_ctx_data, context_images=None, context_index=None)
    with pytest.raises(BundleError, match="context images"):  # the data must fit the bundle
        train_gcbc(no_ctx, bundle, baseline_profile("tiny", "gcbc"), progress=False)


class _PositionEncoder:
    """The tiny bundle with its encoder swapped for the dot's true position: the tiny
    encoder's latents carry almost no action information, so they cannot show whether
    GCBC learns; this isolates GCBC's own sampling, alignment and regression."""

    latent_dim = 2

    def __init__(self, model):
        self._model = model

    def __getattr__(self, name):
        return getattr(self._model, name)

    def encode(self, images):
        from synthetic import dot_position
        return dot_position(images)


def test_latent_gcbc_predicts_held_out_actions(tiny_bundle, dot_data, tmp_path, monkeypatch):
    from synthetic import dot_dataset, dot_position

    import training.companions as companions
    real_load = companions.load_bundle
    monkeypatch.setattr(companions, "load_bundle",
                        lambda path, env_id=None: _PositionEncoder(real_load(path, env_id)))
    bundle = _copy(tiny_bundle, tmp_path)
    cfg = dataclasses.replace(baseline_profile("tiny", "gcbc"), iterations=500)
    train_gcbc(dot_data, bundle, cfg, progress=False)
    pi = load_goal_policy(bundle, "gcbc")
    held = dot_dataset(20, 8, seed=7)  # trajectories GCBC never saw
    z = dot_position(held.obs.reshape(-1, 64, 64, 3)).reshape(20, 9, 2)
    ep, t, tg = map(np.array, zip(*[(e, t, g) for e in range(20) for t in range(8)
                                    for g in range(t + 1, 9)]))
    a = held.actions[ep, t]
    err = ((pi.act(z[ep, t], z[ep, tg]) - a) ** 2).sum(-1)
    zero = (a ** 2).sum(-1)
    mean = ((a - dot_data.actions.reshape(-1, 2).mean(0)) ** 2).sum(-1)
    assert err.mean() < 0.85 * min(zero.mean(), mean.mean()), (err.mean(), zero.mean())
    one_step = tg == t + 1  # the goal one step ahead pins the action down
    assert err[one_step].mean() < 0.6 * zero[one_step].mean()
