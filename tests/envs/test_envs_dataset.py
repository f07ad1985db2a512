"""Dataset collection, resumption after an interruption, verification on load, coverage."""

from __future__ import annotations

import json

import numpy as np
import pytest

import envs
import envs.dataset as ds
from envs.dataset import DatasetError

pytestmark = pytest.mark.pybullet

SMALL = {"episodes": 25, "horizon": 6, "shard_size": 10}  # 3 shards (10, 10, 5)


def _files(path):
    return {f.name: f.read_bytes() for f in sorted(path.iterdir()) if f.name != "meta.json"}


@pytest.fixture(scope="module")
def blocks_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "blocks"
    envs.collect("BlockS", out, seed=3, progress=False, **SMALL)
    return out


@pytest.fixture(scope="module")
def param_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "param"
    envs.collect("BlockParam", out, episodes=12, horizon=5, per_context=4, shard_size=5,
                 progress=False)
    return out


def test_collect_and_load_shapes(blocks_dir):
    d = envs.load_dataset(blocks_dir, "BlockS")
    assert d.env_id == "elast/BlockS-v0" and d.n_episodes == 25 and d.horizon == 6
    assert d.obs.shape == (25, 7, 64, 64, 3) and d.obs.dtype == np.uint8
    assert d.actions.shape == (25, 6, 2) and d.actions.dtype == np.float32
    assert d.states.shape == (25, 7, 2) and d.states.dtype == np.float32
    assert d.context_index is None and d.context_images is None and d.context_params is None
    assert np.abs(d.actions).max() <= 1.0
    meta = d.meta
    assert meta["complete"] and meta["n_shards"] == 3 and meta["seed"] == 3
    assert meta["state_layout"] == ["x", "y"] and meta["action_low"] == [-1.0, -1.0]
    assert [s["episodes"] for s in meta["shards"]] == [10, 10, 5]
    env = envs.make("BlockS")
    try:  # each image is the rendering of its recorded state
        for i, t in ((0, 0), (7, 3), (24, 6)):
            np.testing.assert_array_equal(d.obs[i, t], env.unwrapped.render_state(d.states[i, t]))
    finally:
        env.close()
    # actions are held: fewer changes than steps
    changes = np.any(np.diff(d.actions, axis=1) != 0, axis=-1).mean()
    assert 0.05 < changes < 0.6


def test_parameterised_dataset(param_dir):
    d = envs.load_dataset(param_dir, "blockparam")
    assert d.n_contexts == 3 and d.context_params.shape == (3, 1)
    assert d.context_images.shape == (3, 64, 64, 3) and d.context_images.dtype == np.uint8
    np.testing.assert_array_equal(d.context_index, np.repeat(np.arange(3), 4))
    np.testing.assert_array_equal(d.states[:, :, 2], d.context_params[d.context_index, 0][:, None]
                                  * np.ones((1, 6), np.float32))
    env = envs.make("BlockParam")
    try:
        np.testing.assert_array_equal(d.context_images[1],
                                      env.unwrapped.context_image(d.context_params[1]))
        cov = envs.coverage(d, env)
        assert cov.per_context.shape == (3,) and 0 < cov.fraction <= 1
    finally:
        env.close()


def test_interrupted_collection_resumes_bitwise(tmp_path, monkeypatch, blocks_dir):
    out = tmp_path / "interrupted"

    def crash(path, index):
        if index == 0:
            raise KeyboardInterrupt("simulated interruption after shard 0")

    monkeypatch.setattr(ds, "_after_shard", crash)
    with pytest.raises(KeyboardInterrupt):
        envs.collect("BlockS", out, seed=3, progress=False, **SMALL)
    assert (out / "shard_00000.npz").exists() and not (out / "shard_00001.npz").exists()
    with pytest.raises(DatasetError, match="interrupted.*rerun the same collect command"):
        envs.load_dataset(out)
    monkeypatch.setattr(ds, "_after_shard", lambda path, index: None)
    r = envs.collect("BlockS", out, seed=3, progress=False, **SMALL)
    assert (r.shards_skipped, r.shards_written) == (1, 2)
    assert _files(out) == _files(blocks_dir)  # bitwise what an uninterrupted run wrote
    a, b = envs.load_dataset(out), envs.load_dataset(blocks_dir)
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.states, b.states)
    again = envs.collect("BlockS", out, seed=3, progress=False, **SMALL)  # complete: no-op
    assert again.shards_written == 0


def test_interrupted_parameterised_collection_resumes_bitwise(tmp_path, monkeypatch, param_dir):
    out = tmp_path / "p"

    def crash(path, index):
        if index == 1:
            raise RuntimeError("boom")

    monkeypatch.setattr(ds, "_after_shard", crash)
    kw = {"episodes": 12, "horizon": 5, "per_context": 4, "shard_size": 5, "progress": False}
    with pytest.raises(RuntimeError):
        envs.collect("BlockParam", out, **kw)
    monkeypatch.setattr(ds, "_after_shard", lambda path, index: None)
    envs.collect("BlockParam", out, **kw)
    assert _files(out) == _files(param_dir)


def test_workers_collect_the_same_bytes_and_keep_finished_shards(tmp_path, monkeypatch,
                                                                  blocks_dir, param_dir):
    """``workers`` > 1: shards from spawned processes are the bytes one process writes (the
    parameterised contexts too); an interrupt keeps the shards stored and a rerun with
    another worker count completes the same dataset."""
    out = tmp_path / "w"
    r = envs.collect("BlockS", out, seed=3, progress=False, workers=2, **SMALL)
    assert r.shards_written == 3 and _files(out) == _files(blocks_dir)
    kw = {"episodes": 12, "horizon": 5, "per_context": 4, "shard_size": 5, "progress": False}
    envs.collect("BlockParam", tmp_path / "wp", workers=3, **kw)
    assert _files(tmp_path / "wp") == _files(param_dir)

    def crash(path, index):
        raise KeyboardInterrupt("simulated interruption after the first stored shard")

    monkeypatch.setattr(ds, "_after_shard", crash)
    with pytest.raises(KeyboardInterrupt):
        envs.collect("BlockS", tmp_path / "wi", seed=3, progress=False, workers=2, **SMALL)
    kept = [f.name for f in (tmp_path / "wi").glob("shard_*.npz")]
    assert len(kept) == 1 and not list((tmp_path / "wi").glob("*.tmp"))
    monkeypatch.setattr(ds, "_after_shard", lambda path, index: None)
    r = envs.collect("BlockS", tmp_path / "wi", seed=3, progress=False, workers=1, **SMALL)
    assert (r.shards_skipped, r.shards_written) == (1, 2)
    assert _files(tmp_path / "wi") == _files(blocks_dir)
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        envs.collect("BlockS", tmp_path / "bad", seed=3, progress=False, workers=0, **SMALL)


def test_corrupted_shard_is_refused_then_recollected(tmp_path, blocks_dir):
    out = tmp_path / "corrupt"
    out.mkdir()
    for name, data in _files(blocks_dir).items():
        (out / name).write_bytes(data)
    (out / "meta.json").write_bytes((blocks_dir / "meta.json").read_bytes())
    shard = out / "shard_00001.npz"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="shard_00001.npz does not match its sha256"):
        envs.load_dataset(out)
    r = envs.collect("BlockS", out, seed=3, progress=False, **SMALL)
    assert r.shards_written == 1
    assert _files(out) == _files(blocks_dir)


def test_other_env_and_other_settings_are_refused(tmp_path, blocks_dir):
    with pytest.raises(DatasetError, match="dataset of elast/BlockS-v0, not of elast/BlockAsym"):
        envs.load_dataset(blocks_dir, "BlockAsym")
    with pytest.raises(DatasetError, match="seed: 3 there, 4 asked.*--overwrite"):
        envs.collect("BlockS", blocks_dir, seed=4, progress=False, **SMALL)
    with pytest.raises(DatasetError, match="env_id"):
        envs.collect("BlockAsym", blocks_dir, seed=3, progress=False, **SMALL)
    out = tmp_path / "over"
    envs.collect("BlockS", out, episodes=3, horizon=2, progress=False)
    r = envs.collect("BlockS", out, episodes=4, horizon=2, progress=False, overwrite=True)
    assert r.shards_written == 1 and envs.load_dataset(out).n_episodes == 4
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not a dataset directory"):
        envs.collect("BlockS", foreign, episodes=2, horizon=2, progress=False)


def test_missing_and_malformed_datasets_are_refused(tmp_path, blocks_dir):
    with pytest.raises(DatasetError, match="no dataset directory"):
        envs.load_dataset(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no meta.json.*interrupted"):
        envs.load_dataset(tmp_path / "empty")
    out = tmp_path / "bad"
    out.mkdir()
    meta = json.loads((blocks_dir / "meta.json").read_text())
    for name, data in _files(blocks_dir).items():
        (out / name).write_bytes(data)
    with np.load(out / "shard_00002.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["states"] = arrays["states"].astype(np.float64)  # wrong dtype, right checksum
    blob = ds._npz_bytes(arrays)
    (out / "shard_00002.npz").write_bytes(blob)
    meta["shards"][2]["sha256"] = ds._sha256(blob)
    (out / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="meta.json was edited"):
        envs.load_dataset(out)
    meta["meta_sha256"] = ds._meta_sha(meta)  # as the collector writes it
    (out / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="states is float64 .* expected float32"):
        envs.load_dataset(out)
    (out / "shard_00001.npz").unlink()
    with pytest.raises(DatasetError, match="shard_00001.npz is missing"):
        envs.load_dataset(out)


def test_coverage_of_a_small_dataset(blocks_dir):
    d = envs.load_dataset(blocks_dir, images=False)
    assert d.obs is None and d.n_episodes == 25
    cov = envs.coverage(d)  # makes its own env from d.env_id
    assert cov.per_context is None and cov.cells == 16 and cov.n_states == 25 * 7
    assert 0.05 < cov.fraction < 1.0
    with pytest.raises(DatasetError, match="motion is defined for the Metaworld datasets"):
        ds.motion_summary(d)  # and coverage, conversely, only for the planar envs


@pytest.mark.parametrize("damage,says", [
    ("{not json", "meta.json is not valid JSON"),
    ("[1]", "holds a JSON list, not an object"),
    ("drop:horizon", "lacks 'horizon'"),
    ("edit", "meta.json was edited"),
])
def test_a_damaged_meta_json_is_refused_by_name(tmp_path, blocks_dir, damage, says):
    out = tmp_path / "bad"
    out.mkdir()
    for name, data in _files(blocks_dir).items():
        (out / name).write_bytes(data)
    meta = json.loads((blocks_dir / "meta.json").read_text())
    if damage.startswith("drop:"):
        del meta[damage[5:]]
        text = json.dumps(meta)
    elif damage == "edit":
        meta["episodes"] += 1
        text = json.dumps(meta)
    else:
        text = damage
    (out / "meta.json").write_text(text)
    with pytest.raises(DatasetError, match=says):
        envs.load_dataset(out)
