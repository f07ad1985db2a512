"""Training tier: losses decrease, bundles round-trip, bad bundles and NaNs are refused."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from training import BundleError, as_training_data, load_bundle, profile, train
from training.bundle import build_modules
from training.fit import fit

pytestmark = pytest.mark.training


def _modules(data, kind="cpc"):
    cfg = profile("tiny", encoder_kind=kind, use_context=data.has_context)
    mean = data.mean_image()
    m = build_modules(cfg, action_dim=2, mean_image=mean,
                      context_mean_image=data.mean_context_image(),
                      step_mean=np.zeros(16), step_std=np.full(16, 0.1),
                      pixel_std=data.pixel_std(mean))
    return cfg, m


def _first_last(losses, n=5):
    return float(np.mean(losses[:n])), float(np.mean(losses[-n:]))


@pytest.mark.parametrize("kind", ["cpc", "vae", "vae_dyn"])
def test_encoder_loss_decreases(dot_data, kind):
    torch.manual_seed(0)
    cfg, m = _modules(dot_data, kind)
    if kind == "vae_dyn":
        from dataclasses import replace

        from training.models import VAEEncoder
        m["encoder"] = VAEEncoder(replace(cfg.vae, dynamics_weight=1.0), 3, 2)
    enc, norm = m["encoder"], m["normaliser"]
    opt = torch.optim.Adam(enc.parameters(), lr=1e-3 if kind == "cpc" else 3e-3)
    losses = []
    ep, t, _ = dot_data.sample_windows(16, 1)  # one fixed batch: the loss must fall on it
    imgs, acts = dot_data.windows(ep, t, 1)
    x = norm(torch.from_numpy(imgs.reshape(-1, 64, 64, 3)))
    for it in range(30):
        loss, metrics = enc.loss(x, torch.from_numpy(acts), min(1.0, it / 10))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(metrics["infonce"] if kind == "cpc" else metrics["recon"])
    first, last = _first_last(losses)
    assert last < (0.8 if kind == "cpc" else 0.9) * first, (first, last)


def test_mlp_losses_decrease(dot_data):
    torch.manual_seed(0)
    _, m = _modules(dot_data)
    z = torch.randn(512, 16)
    a = torch.rand(512, 2) * 2 - 1
    zn = z + 0.1 * torch.tanh(z[:, :2].sum(-1, keepdim=True) + a.sum(-1, keepdim=True))
    for name, lossf in [
        ("ensemble", lambda i: m["ensemble"].loss(torch.cat([z, a], 1)[i].expand(3, -1, -1),
                                                   zn[i].expand(3, -1, -1))),
        ("density", lambda i: m["density"].loss(z[i], zn[i])),
        ("policy", lambda i: m["policy"].loss(z[i], zn[i], a[i])),
    ]:
        opt = torch.optim.Adam(m[name].parameters(), lr=1e-3)
        losses = []
        for _ in range(150):
            idx = torch.randint(0, 512, (64,))
            loss, _ = lossf(idx)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        first, last = _first_last(losses, 10)
        assert last < 0.9 * first, (name, first, last)


def test_context_ae_loss_decreases(dot_ctx_data):
    torch.manual_seed(0)
    _, m = _modules(dot_ctx_data)
    ae, norm = m["context_ae"], m["context_normaliser"]
    opt = torch.optim.Adam(ae.parameters(), lr=1e-3)
    x = norm(torch.from_numpy(dot_ctx_data.context_images))
    losses = []
    for _ in range(40):
        loss, _ = ae.loss(x)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]


def test_bundle_round_trip(tiny_bundle, dot_data):
    model = load_bundle(tiny_bundle, env_id="synthetic/Dot-v0")
    z = model.encode(dot_data.obs[0])
    assert z.shape == (9, 16) and z.dtype == np.float32
    a = dot_data.actions[0]
    pred = model.predict(z[:-1], a)
    assert pred.shape == (3, 8, 16) and pred.dtype == np.float32
    again = load_bundle(tiny_bundle)
    np.testing.assert_array_equal(pred, again.predict(z[:-1], a))
    np.testing.assert_array_equal(model.log_density(z[:-1], z[1:]),
                                  again.log_density(z[:-1], z[1:]))
    cal = model.calibration
    assert set(cal.log_density_thresholds) == {1, 2, 3, 5}
    assert set(cal.variance_thresholds) == {95, 98, 99}
    assert cal.d_avg > 0 and np.all(cal.z_low < cal.z_high)
    from elast_ompl.protocols import Calibration
    assert Calibration.from_any(cal).r_neigh == pytest.approx(1.5 * cal.d_avg)
    # thresholds reject about tau_t percent of the training transitions
    zz = model.encode(dot_data.obs.reshape(-1, 64, 64, 3)).reshape(30, 9, 16)
    logd = model.log_density(zz[:, :-1].reshape(-1, 16), zz[:, 1:].reshape(-1, 16))
    assert abs((logd < cal.log_density_thresholds[5]).mean() - 0.05) < 0.02


def test_trained_model_satisfies_protocol(tiny_bundle):
    from elast_ompl.testing import check_latent_model
    check_latent_model(load_bundle(tiny_bundle))


@pytest.mark.parametrize("single", [False, True])
def test_trained_model_vjp_matches_finite_differences(tiny_bundle, single):
    """Collocation's gradients: the bundle's analytic VJP of the ensemble mean (all members,
    and one member as the D.3 ablation uses) against float32 central differences (eps 1e-2)."""
    from elast_ompl.baselines.rollout import predict_mean_vjp

    model = load_bundle(tiny_bundle)
    if single:
        model = model.single_member(1)
    rng = np.random.default_rng(3)
    z = rng.normal(size=(7, model.latent_dim)).astype(np.float32)
    a = rng.uniform(model.action_low, model.action_high, (7, model.action_dim)).astype(np.float32)
    g = rng.normal(size=(7, model.latent_dim)).astype(np.float32)
    gz, ga = model.predict_mean_vjp(z, a, g)

    class _NoVJP:  # the same model without its VJP: rollout.py falls back to differences
        def __init__(self, m):
            self.m = m

        def predict(self, z, a):
            return self.m.predict(z, a)

        latent_dim = model.latent_dim

    fz, fa = predict_mean_vjp(_NoVJP(model), z, a, g, eps=1e-2)
    scale = np.abs(np.concatenate([fz, fa], 1)).max()
    assert np.abs(gz - fz).max() <= 2e-2 * scale
    assert np.abs(ga - fa).max() <= 2e-2 * scale
    assert np.abs(gz - g).max() > 1e-3 * scale  # the nets' part is not zero


def test_fused_prediction_and_vjp_are_the_separate_calls(tiny_bundle):
    """Collocation's one-pass ``predict_with_vjp`` gives exactly ``predict`` and
    ``predict_mean_vjp`` (bit for bit: the seeds of a grid row must not depend on which ran),
    and through the execution-feedback wrapper the prediction is the corrected one."""
    from elast_ompl.baselines.rollout import predict_mean_and_vjp
    from elast_ompl.feedback import FeedbackCfg, FeedbackModel

    base = load_bundle(tiny_bundle)
    rng = np.random.default_rng(5)
    z = rng.normal(size=(9, base.latent_dim)).astype(np.float32)
    a = rng.uniform(base.action_low, base.action_high, (9, base.action_dim)).astype(np.float32)
    g = rng.normal(size=(9, base.latent_dim)).astype(np.float32)
    for model in (base, base.single_member(2)):
        out, vjp = model.predict_with_vjp(z, a)
        assert np.array_equal(out, model.predict(z, a))
        for x, y in zip(vjp(g), model.predict_mean_vjp(z, a, g)):
            assert x.dtype == np.float32 and np.array_equal(x, y)
    fb = FeedbackModel(base, FeedbackCfg(), stay_put=True)
    step = base.predict(z[:1], a[:1]).mean(0)[0] - z[0]
    assert fb.memory.observe(z[0], z[0] + step, z[0])  # that push went nowhere
    mean, vjp = predict_mean_and_vjp(fb, z, a)
    assert np.array_equal(mean, fb.predict(z, a).mean(0))
    np.testing.assert_allclose(mean[0], z[0], atol=1e-6)  # the recorded push stays put
    assert not np.array_equal(mean, base.predict(z, a).mean(0))
    assert np.array_equal(vjp(g)[0], base.predict_mean_vjp(z, a, g)[0])


def test_context_bundle(tmp_path, dot_ctx_data):
    out = tmp_path / "ctx"
    train(dot_ctx_data, out, profile("tiny", use_context=True), progress=False)
    model = load_bundle(out)
    with pytest.raises(RuntimeError, match="bind_context"):
        model.encode(dot_ctx_data.obs[0])
    with pytest.raises(ValueError, match="context image"):
        model.bind_context(None)
    b0 = model.bind_context(dot_ctx_data.context_images[0])
    b1 = model.bind_context(dot_ctx_data.context_images[1])
    z0, z1 = b0.encode(dot_ctx_data.obs[0]), b1.encode(dot_ctx_data.obs[0])
    assert not np.allclose(z0, z1)  # the context changes the encoding
    assert b0.predict(z0, np.zeros((9, 2), np.float32)).shape == (3, 9, 16)


def test_difference_encoder_context(tmp_path, dot_ctx_data):
    """encoder_context="difference": the encoder sees the image minus its context image, so
    the latent depends on the agent alone (docs/MODELS.md, BlockParam8)."""
    import dataclasses

    from training.models import encoder_channels, encoder_input

    out = tmp_path / "diff"
    cfg = dataclasses.replace(profile("tiny", use_context=True), encoder_context="difference")
    train(dot_ctx_data, out, cfg, progress=False)
    model = load_bundle(out)
    assert model.encoder_context == "difference"
    c0, c1 = dot_ctx_data.context_images[0], dot_ctx_data.context_images[1]
    assert not np.array_equal(c0, c1)
    b0, b1 = model.bind_context(c0), model.bind_context(c1)
    # an image without the agent is its context: zero input, the same latent in every layout
    np.testing.assert_allclose(b0.encode(c0[None]), b1.encode(c1[None]), atol=1e-6)
    x = encoder_input(model._norm, torch.from_numpy(dot_ctx_data.obs[0]), None,
                      torch.from_numpy(np.broadcast_to(c0, dot_ctx_data.obs[0].shape).copy()),
                      "difference")
    assert x.shape[1] == 3 == encoder_channels(True, "difference")
    assert encoder_channels(True, "concat") == 6 and encoder_channels(False, "concat") == 3
    with pytest.raises(ValueError, match="unknown encoder_context 'sum'"):
        encoder_channels(True, "sum")


def test_context_glimpse_reads_the_scene_around_the_agent():
    """The locator comes from the images alone (image minus context image); the window reads
    the context image's grey levels there, and outside the image as 0."""
    from synthetic import render_dot

    from training.models import ContextGlimpse

    pos = np.array([[-0.5, -0.5], [0.15, 0.2], [0.6, -0.7], [0.9, 0.9]])
    imgs = np.stack([render_dot(p, wall_x=0.3) for p in pos])
    ctx = imgs[0].copy()  # the scene without the dot
    ctx[imgs[0, ..., 1] == 30] = 230
    px, ok = ContextGlimpse.agent_pixels(imgs, ctx)
    assert ok.all()
    np.testing.assert_allclose(px, np.clip(np.rint((pos + 1) / 2 * 63), 2, 61), atol=1e-5)
    g = ContextGlimpse(latent_dim=3, radius=4, stride=2)
    z = (np.c_[px[:, ::-1], np.ones(len(pos))] * 0.1 - 1.0).astype(np.float32)  # linear code
    assert g.fit(z, px) < 1e-3  # an exactly linear map is recovered
    grey = g.padded_grey(ctx[None])
    f = g.features(z, grey)
    assert f.shape == (4, 25) and g.n_features == 25
    c, r = px[1].astype(int)
    np.testing.assert_allclose(f[1].reshape(5, 5), ctx.mean(-1)[r - 4:r + 5:2, c - 4:c + 5:2] / 255,
                               rtol=1e-6)
    wall = ctx.mean(-1) < 100
    assert f[1].min() < 0.5 and not wall[r - 4:r + 5:2, c - 4:c + 5:2].all()  # sees the wall
    c, r = px[3].astype(int)  # by the image's corner: the part outside reads 0
    assert (f[3].reshape(5, 5)[-1] == 0).all() and (f[3].reshape(5, 5)[:, -1] == 0).all()


def test_glimpse_bundle(tmp_path, dot_ctx_data, caplog, monkeypatch):
    """With context_glimpse the heads take the window as input, the bundle round-trips, a
    poor locator is warned about, and without a context image the option is refused."""
    import dataclasses
    import logging

    import training.pipeline as pipeline

    cfg = dataclasses.replace(profile("tiny", use_context=True), context_glimpse=4)
    monkeypatch.setattr(pipeline, "GLIMPSE_LOCATOR_WARN_PX", 0.0)  # any error is "poor"
    with caplog.at_level(logging.WARNING, logger="training.pipeline"):
        r = train(dot_ctx_data, tmp_path / "g", cfg, progress=False)
    assert "encoder_context='difference'" in caplog.text
    assert 0 <= r.final_metrics["glimpse"]["locator_rms_px"] < 20
    assert r.final_metrics["glimpse"]["frames_located"] == 1.0
    model = load_bundle(tmp_path / "g").bind_context(dot_ctx_data.context_images[0])
    z = model.encode(dot_ctx_data.obs[0])
    a = dot_ctx_data.actions[0]
    x = model._with_c(z[:-1], a)
    assert x.shape[1] == 16 + 2 + 16 + 25
    np.testing.assert_array_equal(x[:, -25:], model._glimpse.features(z[:-1], model._gmap))
    assert np.isfinite(model.predict(z[:-1], a)).all()
    # collocation's fused pass reads the same window: the same numbers as the two calls
    out, vjp = model.predict_with_vjp(z[:-1], a)
    assert np.array_equal(out, model.predict(z[:-1], a))
    g = np.ones_like(z[:-1])
    for x1, x2 in zip(vjp(g), model.predict_mean_vjp(z[:-1], a, g)):
        assert np.array_equal(x1, x2)
    with pytest.raises(ValueError, match="one row per transition"):
        vjp(g[:1])
    assert np.isfinite(model.log_density(z[:-1], z[1:])).all()
    # the window is part of the input: another scene at the same latents, other predictions
    other = model.bind_context(np.full_like(dot_ctx_data.context_images[0], 30))
    assert not np.allclose(other._with_c(z[:-1], a)[:, -25:], x[:, -25:])
    with pytest.raises(ValueError, match="context_glimpse needs a parameterised"):
        build_modules(dataclasses.replace(profile("tiny"), context_glimpse=4), action_dim=2,
                      mean_image=np.zeros((64, 64, 3), np.float32), context_mean_image=None,
                      step_mean=np.zeros(16), step_std=np.ones(16))


def _recording_fit(monkeypatch, fail_at=None):
    """Wrap the pipeline's fit: {stage: FitResult} of each stage run, optionally raising
    KeyboardInterrupt when ``fail_at`` starts."""
    import training.fit
    import training.pipeline as pipeline
    real_fit, done = training.fit.fit, {}  # the original, whatever wraps it already

    def fit(stage, *a, **kw):
        if stage == fail_at:
            raise KeyboardInterrupt
        done[stage] = real_fit(stage, *a, **kw)
        return done[stage]
    monkeypatch.setattr(pipeline, "fit", fit)
    return done


def test_reuse_representation(tmp_path, tiny_ctx_bundle, dot_ctx_data, dot_data, monkeypatch):
    """--reuse-representation keeps the encoder and context AE bitwise and retrains the
    heads; a bundle of another representation config or dataset is refused."""
    import dataclasses

    cfg = dataclasses.replace(profile("tiny", use_context=True), context_glimpse=4)
    done = _recording_fit(monkeypatch)
    train(dot_ctx_data, tmp_path / "r", cfg, progress=False,
          reuse_representation=tiny_ctx_bundle)
    a = torch.load(tiny_ctx_bundle / "weights.pt")
    b = torch.load(tmp_path / "r" / "weights.pt")
    for stage in ("encoder", "context_ae", "normaliser"):
        assert all(torch.equal(a[stage][k], b[stage][k]) for k in a[stage])
    assert "glimpse" in b and "glimpse" not in a
    for stage in ("context_ae", "encoder"):  # not trained again
        assert done[stage].resumed_from == done[stage].iterations
    assert done["ensemble"].resumed_from == 0
    with pytest.raises(BundleError, match="its seed differ"):
        train(dot_ctx_data, tmp_path / "s", dataclasses.replace(cfg, seed=3), progress=False,
              reuse_representation=tiny_ctx_bundle)
    with pytest.raises(BundleError, match="another dataset"):
        train(as_training_data(__import__("synthetic").dot_dataset(30, 8, seed=2, n_contexts=3)),
              tmp_path / "d", cfg, progress=False, reuse_representation=tiny_ctx_bundle)


def test_wrong_env_refused(tiny_bundle):
    with pytest.raises(BundleError, match="not for elast/BlockS-v0"):
        load_bundle(tiny_bundle, env_id="elast/BlockS-v0")


def test_mismatched_config_refused(tiny_bundle, tmp_path):
    from training.bundle import BUNDLE_FILES, seal_config
    bad = tmp_path / "bad"
    shutil.copytree(tiny_bundle, bad)
    conf = json.loads((bad / "config.json").read_text())
    conf["train_cfg"]["ensemble"]["hidden"] = [32, 32, 32]
    (bad / "config.json").write_text(json.dumps(conf))
    with pytest.raises(BundleError, match="config.json was edited"):
        load_bundle(bad)
    # sealed again (as a run of another config writes it), the weights no longer fit
    (bad / "config.json").write_text(json.dumps(seal_config(bad, conf, BUNDLE_FILES)))
    with pytest.raises(BundleError, match="do not match config.json"):
        load_bundle(bad)


@pytest.mark.parametrize("name,damage,says", [
    ("config.json", "missing", "config.json is missing"),
    ("config.json", "{not json", "config.json is not valid JSON"),
    ("config.json", "[1, 2]", "holds a JSON list, not an object"),
    ("config.json", "drop:env_id", "lacks 'env_id'"),
    ("calibration.json", "missing", "calibration.json is missing"),
    ("calibration.json", "{not json", "calibration.json does not match config.json"),
    ("calibration.json", "edit", "calibration.json does not match config.json"),
    ("fingerprint.json", "edit", "fingerprint.json does not match config.json"),
])
def test_a_damaged_bundle_file_is_refused_by_name(tiny_bundle, tmp_path, name, damage, says):
    bad = tmp_path / "bad"
    shutil.copytree(tiny_bundle, bad)
    f = bad / name
    if damage == "missing":
        f.unlink()
    elif damage.startswith("drop:"):
        conf = json.loads(f.read_text())
        del conf[damage[5:]]
        f.write_text(json.dumps(conf))
    elif damage == "edit":
        obj = json.loads(f.read_text())
        obj["edited"] = 1
        f.write_text(json.dumps(obj))
    else:
        f.write_text(damage)
    with pytest.raises(BundleError, match=says):
        load_bundle(bad)


def test_corrupt_or_incomplete_bundle_refused(tiny_bundle, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(tiny_bundle, bad)
    with open(bad / "weights.pt", "ab") as f:
        f.write(b"x")
    with pytest.raises(BundleError, match="checksum"):
        load_bundle(bad)
    (bad / "config.json").unlink()
    with pytest.raises(BundleError, match="config.json is missing"):
        load_bundle(bad)
    with pytest.raises(BundleError, match="no model bundle"):
        load_bundle(tmp_path / "nowhere")


def test_nan_inputs_and_outputs_raise(tiny_bundle):
    model = load_bundle(tiny_bundle)
    z = np.zeros((4, 16), np.float32)
    a = np.zeros((4, 2), np.float32)
    z_nan = z.copy()
    z_nan[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        model.predict(z_nan, a)
    with pytest.raises(ValueError, match=r"shape \(B, 16\)"):
        model.log_density(z[:, :8], z)
    with pytest.raises(ValueError, match="uint8"):
        model.encode(np.zeros((2, 64, 64, 3), np.float32))
    with pytest.raises(ValueError, match="images\\[None\\]"):
        model.encode(np.zeros((64, 64, 3), np.uint8))
    model._ensemble.layers[0][0][:] = np.nan
    with pytest.raises(FloatingPointError, match="corrupt"):
        model.predict(z, a)


def test_collapse_is_detected(tmp_path):
    from synthetic import dot_dataset
    ds = dot_dataset(10, 4)
    ds.obs[:] = ds.obs[0, 0]  # every frame the same: nothing to learn
    with pytest.raises(FloatingPointError, match="collapsed"):
        train(as_training_data(ds), tmp_path / "c", profile("tiny"), progress=False)


def test_fit_resumes_bitwise(tmp_path):
    def run(work, stop_at=None):
        torch.manual_seed(0)
        net = torch.nn.Linear(4, 1)
        target = torch.randn(256, 1)
        x = torch.randn(256, 4)

        def step(it):
            if it == stop_at:
                raise KeyboardInterrupt
            idx = torch.randint(0, 256, (16,))
            loss = (net(x[idx]) - target[idx]).pow(2).mean()
            return loss, {"mse": loss.item()}
        fit("lin", net, step, 30, 1e-2, work, checkpoint_every=5, progress=False)
        return net.weight.detach().clone()

    whole = run(tmp_path / "a")
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "b", stop_at=17)
    assert (tmp_path / "b" / "lin.ckpt").exists()
    resumed = run(tmp_path / "b")
    torch.testing.assert_close(whole, resumed, rtol=0, atol=0)


def test_interrupted_training_resumes(tmp_path, dot_data, monkeypatch):
    import training.pipeline as pipeline
    real_fit = pipeline.fit

    def failing_fit(stage, *a, **kw):
        if stage == "density":
            raise KeyboardInterrupt
        return real_fit(stage, *a, **kw)
    monkeypatch.setattr(pipeline, "fit", failing_fit)
    with pytest.raises(KeyboardInterrupt):
        train(dot_data, tmp_path / "m", profile("tiny"), progress=False)
    with pytest.raises(BundleError, match="interrupted"):
        load_bundle(tmp_path / "m")
    with pytest.raises(RuntimeError, match="another config"):
        train(dot_data, tmp_path / "m", profile("tiny", seed=3), progress=False)
    runs = {}

    def recording_fit(stage, *a, **kw):
        runs[stage] = real_fit(stage, *a, **kw)
        return runs[stage]
    monkeypatch.setattr(pipeline, "fit", recording_fit)
    r = train(dot_data, tmp_path / "m", profile("tiny"), progress=False)
    enc = runs["encoder"]
    assert enc.resumed_from == enc.iterations  # finished before: not trained again
    # the recorded time counts the interrupted run's training too
    assert r.stage_seconds["encoder"] == enc.seconds > 0
    assert enc.earlier_seconds <= enc.seconds < enc.earlier_seconds + 1.0
    assert r.seconds >= enc.earlier_seconds
    load_bundle(tmp_path / "m")


def test_in_place_reuse_resumes_after_an_interruption(tmp_path, tiny_ctx_bundle,
                                                      dot_ctx_data, monkeypatch):
    """`--out B --overwrite --reuse-representation B`, interrupted and rerun as it was:
    it resumes (the finished stages are not trained again), even when the interruption
    left B without its config.json (the run keeps its own copy of the representation)."""
    import dataclasses

    import training.pipeline as pipeline
    bundle = tmp_path / "b"
    shutil.copytree(tiny_ctx_bundle, bundle)
    src_sha = json.loads((bundle / "config.json").read_text())["weights_sha256"]
    cfg = dataclasses.replace(profile("tiny", use_context=True), context_glimpse=4)
    _recording_fit(monkeypatch, fail_at="policy")
    with pytest.raises(KeyboardInterrupt):
        train(dot_ctx_data, bundle, cfg, progress=False, overwrite=True,
              reuse_representation=bundle)
    assert (bundle / ".work" / pipeline.REUSED_FILE).exists()
    (bundle / "config.json").unlink()  # as if stopped while the bundle was rewritten
    with pytest.raises(BundleError, match="its seed differ"):  # the copy is checked too
        train(dot_ctx_data, bundle, dataclasses.replace(cfg, seed=3), progress=False,
              overwrite=True, reuse_representation=bundle)
    done = _recording_fit(monkeypatch)
    train(dot_ctx_data, bundle, cfg, progress=False, overwrite=True,
          reuse_representation=bundle)
    for stage in ("encoder", "ensemble", "density"):  # resumed, not trained again
        assert done[stage].resumed_from == done[stage].iterations
    assert done["policy"].resumed_from == 0
    conf = json.loads((bundle / "config.json").read_text())
    assert conf["same_representation_as"] == [src_sha]
    assert "encoder" in conf["final_metrics"]  # the reused stage's record is kept
    a = torch.load(tiny_ctx_bundle / "weights.pt")
    b = torch.load(bundle / "weights.pt")
    assert all(torch.equal(a["encoder"][k], b["encoder"][k]) for k in a["encoder"])
    load_bundle(bundle)


def test_env_overrides_apply_to_their_env_only():
    from training.config import ENV_TRAIN_OVERRIDES

    bp8 = profile("quick", use_context=True, env_id="elast/BlockParam8-v0")
    assert bp8.encoder_context == ENV_TRAIN_OVERRIDES["elast/BlockParam8-v0"]["encoder_context"]
    assert bp8.context_glimpse == 8
    assert profile("quick", use_context=True, env_id="elast/BlockParam-v0").encoder_context == \
        "concat"  # the appendix's input elsewhere
    assert profile("quick", use_context=True).encoder_context == "concat"
    assert profile("tiny", use_context=True, env_id="elast/BlockParam8-v0") == \
        profile("tiny", use_context=True)  # the test profile stays as it is


def test_a_run_interrupted_before_a_new_config_field_resumes(tmp_path):
    """A .work stamp written before a TrainCfg field existed (here encoder_context) is the
    field's default: the run resumes; a real difference is still refused."""
    from training.fit import prepare_work_dir
    from training.pipeline import normalise_stamp as norm

    cfg = profile("tiny")
    old = cfg.to_dict()
    del old["encoder_context"]
    work = tmp_path / ".work"
    work.mkdir()
    (work / "train_cfg.json").write_text(json.dumps({"cfg": old, "env_id": "e"}))
    prepare_work_dir(work, {"cfg": cfg.to_dict(), "env_id": "e"}, False, normalise=norm)
    other = profile("tiny", seed=5).to_dict()
    with pytest.raises(RuntimeError, match="another config"):
        prepare_work_dir(work, {"cfg": other, "env_id": "e"}, False, normalise=norm)


def test_torch_threads_is_scoped():
    """The training functions' ``threads`` leaves torch's thread count as it found it."""
    from training.fit import torch_threads
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with torch_threads(None):
        assert torch.get_num_threads() == before


def test_repository_paths_import_without_torch():
    """``training.paths`` is the one definition of the repository's directories, readable
    without importing torch (the `elast` parser's start-up)."""
    import subprocess
    import sys
    from pathlib import Path

    from training.bundle import SHIPPED_MODELS_DIR
    code = ("import sys, training.paths as p\n"
            "assert 'torch' not in sys.modules, 'training.paths imported torch'\n"
            "print(p.MODELS_DIR)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert Path(out.stdout.strip()) == SHIPPED_MODELS_DIR


def _open_loop_error(bundle, data, steps: int) -> float:
    """Mean latent error of ``steps``-step open-loop predictions of the recorded actions
    from every episode's start, against the recorded frames' latents."""
    model = load_bundle(bundle)
    z = np.stack([model.encode(ep) for ep in data.obs])  # (N, T+1, D)
    zz = z[:, 0]
    for h in range(steps):
        zz = model.predict(zz, data.actions[:, h]).mean(0)
    return float(np.linalg.norm(zz - z[:, steps], axis=1).mean())


@pytest.mark.slow
def test_ensemble_rollout_steps_lower_the_open_loop_error(tmp_path, tiny_bundle, dot_data):
    """``ensemble.rollout_steps``: the members learn from their own chained predictions,
    which lowers the open-loop error of a 4-step rollout against one-step training on the
    same encoder and budget (measured 0.77 against 0.95)."""
    import dataclasses

    from training.config import EnsembleCfg
    errs = {}
    for H in (1, 4):
        cfg = dataclasses.replace(profile("tiny"),
                                  ensemble=EnsembleCfg(iterations=200, rollout_steps=H))
        train(dot_data, tmp_path / f"h{H}", cfg, progress=False, reuse_representation=tiny_bundle)
        errs[H] = _open_loop_error(tmp_path / f"h{H}", dot_data, 4)
    assert errs[4] < 0.95 * errs[1], errs


def test_ensemble_rollout_steps(tmp_path, tiny_bundle, dot_data, tiny_ctx_bundle, dot_ctx_data):
    """A rollout longer than the episodes is refused with what to change; on context data
    the rollouts train and the bundle records their length."""
    import dataclasses

    from training.config import EnsembleCfg
    long = dataclasses.replace(profile("tiny"), ensemble=EnsembleCfg(rollout_steps=9))
    with pytest.raises(ValueError, match="rollout_steps 9 is longer than the dataset's"):
        train(dot_data, tmp_path / "long", long, progress=False, reuse_representation=tiny_bundle)
    ctx = dataclasses.replace(profile("tiny", use_context=True),
                              ensemble=EnsembleCfg(iterations=20, rollout_steps=8))
    train(dot_ctx_data, tmp_path / "ctx", ctx, progress=False,
          reuse_representation=tiny_ctx_bundle)
    conf = json.loads((tmp_path / "ctx" / "config.json").read_text())
    assert conf["train_cfg"]["ensemble"]["rollout_steps"] == 8
