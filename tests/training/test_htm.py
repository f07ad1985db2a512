"""Training tier: HTM (appendix C.6) trains its three nets beside a bundle, calibrates its
connectivity score, stores sealed, loads for planning (with and without a context) and
refuses what is not its own."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from training import BundleError
from training.htm import HTMCfg, htm_dir, htm_profile, load_htm, train_htm

pytestmark = pytest.mark.training


def _train(bundle, data, tmp_path_factory, name):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp(name) / "b"
    shutil.copytree(bundle, out, ignore=shutil.ignore_patterns("baselines"))
    r = train_htm(data, out, htm_profile("tiny"), progress=False)
    return out, r


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_bundle, dot_data):
    return _train(tiny_bundle, dot_data, tmp_path_factory, "htm")


def test_profiles_and_cfg():
    assert htm_profile("quick").cvae_iterations == 1500
    assert htm_profile("paper").connect_iterations == 10000
    with pytest.raises(ValueError, match="edge_quantile"):
        HTMCfg(edge_quantile=1.0)


def test_train_store_load_and_plan_with_it(trained, dot_data):
    bundle, r = trained
    conf = json.loads((htm_dir(bundle) / "config.json").read_text())
    assert conf["kind"] == "htm" and 0 <= conf["connect_auc"] <= 1
    assert conf["edge_logit"] <= conf["near_logit"]
    assert {"cvae_recon", "connect_infonce", "inverse_mse"} <= set(r.final_metrics)
    mem = load_htm(bundle, env_id="synthetic/Dot-v0")
    imgs = mem.hallucinate(5, None, seed=0)
    assert imgs.shape == (5, 64, 64, 3) and imgs.dtype == np.uint8
    assert np.array_equal(imgs, mem.hallucinate(5, None, seed=0))
    e = mem.embed(dot_data.obs[0, :3], None)
    assert mem.logits(e, e).shape == (3, 3)
    a = mem.act(dot_data.obs[0, 0], dot_data.obs[0, 1], None)
    assert a.shape == (2,) and np.all(np.abs(a) <= 1)


def test_a_context_memory_needs_the_context(tmp_path_factory, tiny_ctx_bundle, dot_ctx_data):
    bundle, _ = _train(tiny_ctx_bundle, dot_ctx_data, tmp_path_factory, "htm_ctx")
    mem = load_htm(bundle)
    ctx = dot_ctx_data.context_images[0]
    assert mem.hallucinate(2, ctx, seed=1).shape == (2, 64, 64, 3)
    with pytest.raises(BundleError, match="context"):
        mem.hallucinate(2, None, seed=1)


def test_retraining_needs_overwrite_and_another_bundle_is_refused(trained, dot_data,
                                                                  tmp_path, tiny_ctx_bundle):
    bundle, _ = trained
    with pytest.raises(FileExistsError, match="overwrite"):
        train_htm(dot_data, bundle, htm_profile("tiny"), progress=False)
    other = tmp_path / "other"
    shutil.copytree(tiny_ctx_bundle, other, ignore=shutil.ignore_patterns("baselines"))
    shutil.copytree(htm_dir(bundle), htm_dir(other))
    with pytest.raises(BundleError, match="beside another model"):
        load_htm(other)


def test_an_interrupted_run_resumes_at_its_stage(tmp_path, tiny_bundle, dot_data,
                                                 monkeypatch):
    """Interrupted in the connectivity stage: the rerun keeps the finished CVAE stage (and
    its metrics), resumes the connectivity stage and trains the inverse model."""
    torch.set_num_threads(1)
    out = tmp_path / "b"
    shutil.copytree(tiny_bundle, out, ignore=shutil.ignore_patterns("baselines"))
    import training.htm as htm_mod
    real_fit, calls = htm_mod.fit, []

    def interrupted(stage, module, step, iterations, lr, work, **kw):
        calls.append(stage)
        if stage == "htm_connect":
            real_fit(stage, module, step, iterations // 2, lr, work, **kw)
            raise KeyboardInterrupt
        return real_fit(stage, module, step, iterations, lr, work, **kw)

    monkeypatch.setattr(htm_mod, "fit", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_htm(dot_data, out, htm_profile("tiny"), progress=False)
    monkeypatch.setattr(htm_mod, "fit", real_fit)
    assert calls == ["htm_cvae", "htm_connect"]
    with pytest.raises(BundleError, match="interrupted"):
        load_htm(out)
    r = train_htm(dot_data, out, htm_profile("tiny"), progress=False)
    assert r.resumed_from == 20 + 10  # the CVAE stage done, half the connectivity stage
    assert {"cvae_recon", "connect_infonce", "inverse_mse"} <= set(r.final_metrics)
    load_htm(out)
