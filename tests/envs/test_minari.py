"""Datasets round-trip through Minari exactly, and a Minari dataset trains a model."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("minari")
pytest.importorskip("h5py")

import envs  # noqa: E402
from envs.minari_io import export_minari, load_minari  # noqa: E402

pytestmark = pytest.mark.pybullet


@pytest.fixture
def minari_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path


@pytest.mark.parametrize("env", ["BlockS", "BlockParam"])
def test_round_trip_is_exact(minari_dir, env):
    envs.collect(env, minari_dir / "d", episodes=6, seed=3, progress=False)
    ds = envs.load_dataset(minari_dir / "d", env)
    name = export_minari(ds, f"elast/{env}-test-v0")
    back = load_minari(name)
    assert back.env_id == ds.env_id and back.meta["seed"] == 3
    for k in ("obs", "actions", "states", "context_index", "context_images", "context_params"):
        a, b = getattr(ds, k), getattr(back, k)
        assert (a is None and b is None) or np.array_equal(a, b), k
    with pytest.raises(envs.dataset.DatasetError, match="exists already"):
        export_minari(ds, name)


def test_a_minari_dataset_trains_a_model(minari_dir):
    pytest.importorskip("torch")
    from elast_cli.main import main
    from training import load_bundle
    envs.collect("BlockS", minari_dir / "d", episodes=8, seed=0, progress=False)
    assert main(["export-minari", "BlockS", "--data", str(minari_dir / "d"), "--out",
                 "elast/BlockS-small-v0"]) == 0
    from training import as_training_data, profile, train
    ds = load_minari("elast/BlockS-small-v0")
    train(as_training_data(ds), minari_dir / "m", profile("tiny"), progress=False)
    model = load_bundle(minari_dir / "m", env_id="BlockS")
    z = model.encode(ds.obs[0, :2])
    assert z.shape == (2, 16) and np.isfinite(z).all()
    # the command line takes it too, and refuses a Minari dataset of another env
    assert main(["train", "BlockAsym", "--data", "minari:elast/BlockS-small-v0", "--out",
                 str(minari_dir / "m2")]) == 1
