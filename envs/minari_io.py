"""Datasets to and from Minari, the offline-RL dataset format (``pip install minari h5py``;
optional: nothing else in ``envs`` imports it).

An elast dataset becomes a Minari dataset of the same episodes: observations (T + 1 images),
actions (T), zero rewards, no terminations, the last step truncated, and per step in
``infos``: ``state`` (the simulator's true state) and, in parameterised environments,
``context_index`` and ``context_image`` (Minari keeps infos per step only, so the context
image is repeated on every step: about 12 kB a step). The elast dataset's meta.json goes to
the Minari dataset's description as JSON, so the import restores it::

    from envs.minari_io import export_minari, load_minari
    export_minari(envs.load_dataset("data/BlockS", "BlockS"), "elast/BlockS-random-v0")
    ds = load_minari("elast/BlockS-random-v0")    # an envs.Dataset: `elast train` takes it
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from envs.dataset import Dataset, DatasetError

__all__ = ["export_minari", "load_minari", "MINARI_PREFIX"]

#: `elast train ENV --data minari:<dataset id>` trains on a Minari dataset
MINARI_PREFIX = "minari:"


def _minari():
    try:
        import minari
    except ImportError:
        raise DatasetError("Minari is not installed: `pip install minari h5py` (an optional "
                           "dependency of elast-ompl, extra [minari])") from None
    return minari


def export_minari(ds: Dataset, dataset_id: str, *, overwrite: bool = False) -> str:
    """Write ``ds`` as the local Minari dataset ``dataset_id`` (``namespace/name-v0``, in
    Minari's data path, MINARI_DATASETS_PATH); returns the id. ``overwrite`` replaces a
    dataset of that id, otherwise it is refused."""
    minari = _minari()
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    if ds.obs is None:
        raise DatasetError("the dataset was loaded without images (images=False); load it "
                           "with its images to export it")
    if dataset_id in minari.list_local_datasets():
        if not overwrite:
            raise DatasetError(f"a Minari dataset {dataset_id!r} exists already; choose "
                               "another name or pass --overwrite")
        minari.delete_dataset(dataset_id)
    n, t1 = ds.obs.shape[:2]
    buffers = []
    for ep in range(n):
        infos: dict[str, Any] = {"state": ds.states[ep]}
        if ds.context_index is not None:
            ci = int(ds.context_index[ep])
            infos["context_index"] = np.full(t1, ci, np.int64)
            infos["context_image"] = np.repeat(ds.context_images[ci][None], t1, axis=0)
        truncations = np.zeros(t1 - 1, bool)
        truncations[-1] = True
        buffers.append(EpisodeBuffer(
            id=ep, observations=ds.obs[ep], actions=ds.actions[ep],
            rewards=np.zeros(t1 - 1, np.float64), terminations=np.zeros(t1 - 1, bool),
            truncations=truncations, infos=infos))
    meta = dict(ds.meta)
    if ds.context_params is not None:
        meta["context_params"] = np.asarray(ds.context_params).tolist()
    a_low = np.asarray(ds.meta.get("action_low", -np.ones(ds.actions.shape[-1])), np.float32)
    a_high = np.asarray(ds.meta.get("action_high", np.ones(ds.actions.shape[-1])), np.float32)
    import envs  # noqa: F401 - registers the elast ids with gymnasium
    minari.create_dataset_from_buffers(
        dataset_id=dataset_id, buffer=buffers, env=gym.spec(ds.env_id),
        observation_space=gym.spaces.Box(0, 255, ds.obs.shape[2:], np.uint8),
        action_space=gym.spaces.Box(a_low, a_high, dtype=np.float32),
        algorithm_name="random policy (elast collect)", author="elast-ompl",
        description=json.dumps({"elast_meta": meta}), data_format="hdf5",
        jpeg_encoding=False)  # lossless: the models train on exact pixels
    return dataset_id


def load_minari(dataset_id: str) -> Dataset:
    """A local Minari dataset as an ``envs.Dataset`` (what ``load_dataset`` returns): one
    exported by ``export_minari`` restores its meta.json; any other needs equal-length
    episodes of (64, 64, 3) uint8 images and its env id in the dataset's ``env_spec``."""
    minari = _minari()
    if dataset_id not in minari.list_local_datasets():
        raise DatasetError(f"no local Minari dataset {dataset_id!r}; local: "
                           f"{sorted(minari.list_local_datasets())}")
    md = minari.load_dataset(dataset_id)
    try:
        described = json.loads(md.storage.metadata.get("description") or "{}")
    except ValueError:
        described = {}
    meta = described.get("elast_meta", {}) if isinstance(described, dict) else {}
    meta = meta if isinstance(meta, dict) else {}
    eps = list(md.iterate_episodes())
    if not eps:
        raise DatasetError(f"the Minari dataset {dataset_id!r} holds no episode")
    lengths = {len(e.actions) for e in eps}
    if len(lengths) != 1:
        raise DatasetError(f"{dataset_id!r}: episodes of {sorted(lengths)} steps; elast "
                           "trains on episodes of one length")
    obs = np.stack([np.asarray(e.observations) for e in eps])
    if obs.dtype != np.uint8 or obs.shape[2:] != (64, 64, 3):
        raise DatasetError(f"{dataset_id!r}: observations {obs.shape[2:]} {obs.dtype}; elast "
                           "needs (64, 64, 3) uint8 images")
    actions = np.stack([np.asarray(e.actions, np.float32) for e in eps])
    states = np.stack([np.asarray(e.infos.get("state", np.zeros((obs.shape[1], 0))),
                                  np.float32) for e in eps])
    ci = cimg = cparams = None
    if "context_index" in eps[0].infos:
        if any("context_image" not in e.infos or "context_index" not in e.infos for e in eps):
            raise DatasetError(f"{dataset_id!r}: episodes with a context_index need their "
                               "context_image in infos (as export_minari writes them)")
        ci = np.array([int(e.infos["context_index"][0]) for e in eps], np.int64)
        n_ctx = int(ci.max()) + 1
        cimg = np.zeros((n_ctx, 64, 64, 3), np.uint8)
        for e, c in zip(eps, ci):
            cimg[c] = e.infos["context_image"][0]
        cparams = np.asarray(meta.get("context_params", np.zeros((n_ctx, 0))), np.float32)
    env_id = meta.get("env_id") or getattr(md.spec.env_spec, "id", None)
    if not env_id:
        raise DatasetError(f"{dataset_id!r} names no environment (no elast meta, no env_spec)")
    # the dataset's identity for training's resume and reuse checks: the exported elast
    # meta (seed, shards' checksums) when it is there, and always the Minari id and a
    # checksum of the actions, so two Minari datasets of one environment never look alike
    import hashlib
    meta = {**meta, "env_id": env_id, "source": f"minari:{dataset_id}",
            "seed": meta.get("seed", f"minari:{dataset_id}"), "n_episodes": int(len(eps)),
            "horizon": int(actions.shape[1]),
            "shards": meta.get("shards") or [{"file": f"minari:{dataset_id}", "sha256":
                                              hashlib.sha256(actions.tobytes()).hexdigest()}]}
    meta.pop("context_params", None)
    return Dataset(env_id=env_id, obs=obs, actions=actions, states=states, context_index=ci,
                   context_images=cimg, context_params=cparams, meta=meta)
