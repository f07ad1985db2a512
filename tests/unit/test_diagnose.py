"""`elast diagnose` on an environment without a geodesic: the latent figures are ranked
against the environment's state distance, the wall figures are undefined (NaN)."""

from types import SimpleNamespace

import numpy as np
import pytest

from elast_cli.diagnose import diagnose

STEP = 0.05


class _Model:
    """A model whose latent is the true state (padded), with exact dynamics and a density
    that accepts one-step moves only. ``noise``: latent = random, unrelated to the state."""

    latent_dim = 6
    env_id, encoder_kind = "test/Walk-v0", "stub"

    def __init__(self, states: np.ndarray, noise: bool = False):
        n, t1, s = states.shape
        z = np.zeros((n, t1, self.latent_dim), np.float32)
        z[..., :s] = states
        if noise:
            z = np.random.default_rng(1).permutation(z.reshape(-1, self.latent_dim))
        self._z = z.reshape(-1, self.latent_dim)
        self.calibration = SimpleNamespace(log_density_thresholds={2: -1.5}, d_avg=STEP,
                                           r_neigh=1.5 * STEP)

    def encode(self, images):
        assert len(images) == len(self._z)
        return self._z

    def predict(self, z, a):
        dz = np.zeros_like(z)
        dz[:, :a.shape[1]] = STEP * a
        return np.stack([z + dz] * 3)

    def log_density(self, z, zn):
        return -np.sum((zn - z) ** 2, axis=1) / (3 * STEP ** 2)


def _walk(n=60, t=20, s=3, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (n, t, s)).astype(np.float32)
    start = rng.uniform(-1, 1, (n, 1, s))
    states = np.concatenate([start, start + STEP * np.cumsum(a, axis=1)], axis=1)
    ds = SimpleNamespace(obs=np.zeros((n, t + 1, 64, 64, 3), np.uint8), states=states.astype(
        np.float32), actions=a, context_index=None)
    return ds


class _StateEnv:
    def __init__(self):
        self.unwrapped = self

    @staticmethod
    def state_distances(P, Q):
        return np.linalg.norm(np.asarray(P, float) - np.asarray(Q, float), axis=-1)


def test_state_distance_env_ranks_against_the_state():
    ds = _walk()
    r = diagnose(_Model(ds.states), ds, _StateEnv(), n_graph=600)
    assert r.true_distance == "state"
    assert r.graph_geodesic_spearman > 0.9 and r.latent_position_spearman > 0.95
    assert r.retrieval_top1 > 0.95 and r.dynamics_rel_error < 1e-5
    assert np.isnan(r.wall_shortcut_rejection) and r.wall_shortcut_pairs == 0
    bad = diagnose(_Model(ds.states, noise=True), ds, _StateEnv(), n_graph=600)
    assert abs(bad.latent_position_spearman) < 0.2


def test_an_env_without_any_true_distance_is_refused():
    ds = _walk(n=10, t=5)
    with pytest.raises(ValueError, match="state_distances"):
        diagnose(_Model(ds.states), ds, SimpleNamespace(unwrapped=object()))
