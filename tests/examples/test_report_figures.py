"""Each report figure (elast_cli.report.figures) builds from small inputs on the shipped
BlockS model: a non-blank PNG comes out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from elast_cli.report import figures as rf

ROOT = Path(__file__).resolve().parents[2]


def assert_picture(path: Path) -> None:
    """``path`` is a PNG with something drawn on it."""
    import matplotlib.image

    assert path.exists() and path.suffix == ".png"
    img = matplotlib.image.imread(path)[..., :3]
    assert img.shape[0] > 200 and img.shape[1] > 300
    assert (img.min(axis=2) < 0.9).mean() > 0.01  # not (nearly) all white
    assert img.std() > 0.05


@pytest.fixture(scope="module")
def env():
    pytest.importorskip("pybullet")
    import envs
    e = envs.make("BlockS")
    yield e
    e.close()


@pytest.fixture(scope="module")
def model():
    pytest.importorskip("torch")
    from training import load_bundle
    return load_bundle(ROOT / "models" / "BlockS")


@pytest.fixture(scope="module")
def dataset(env):
    """A tiny stand-in for data/BlockS (not shipped): 120 single-frame episodes at random
    free positions."""
    from envs.dataset import Dataset
    u = env.unwrapped
    pos = u.sample_free_positions(np.random.default_rng(0), 120)
    obs = np.stack([u.render_state(p) for p in pos])[:, None]
    return Dataset(env_id="elast/BlockS-v0", obs=obs, actions=np.zeros((120, 0, 2), np.float32),
                   states=pos[:, None].astype(np.float32), context_index=None,
                   context_images=None, context_params=None, meta={})


@pytest.fixture(scope="module")
def reference(model, dataset):
    return rf.encode_reference(model, dataset, n_points=120)


def test_success_vs_time_figure(tmp_path):
    series = {"ELAST": [{"label": f"n_iter={n}", "time_s": t, "success_mean": m,
                         "success_std": 0.05} for n, t, m in ((1000, 0.02, 0.3),
                                                              (5000, 0.1, 0.8))],
              "CEM": [{"label": "I=10,H=50,K=1000", "time_s": 0.4, "success_mean": 0.5,
                       "success_std": 0.1}]}
    assert_picture(rf.success_vs_time_figure(tmp_path / "t.png", series, title="test"))


@pytest.mark.pybullet
def test_corridor_progress_runs_along_the_s(env):
    end = rf.corridor_end(env)
    assert end[1] < -1.5 or end[1] > 1.5  # a corner of the bottom or the top corridor
    c = env.unwrapped.corridors()
    mid = np.array([[np.mean(b[:2]), np.mean(b[2:])] for b in c])  # corridor centres
    d = rf.corridor_progress(env, mid, end=end)
    assert np.all(np.diff(d) > 0) or np.all(np.diff(d) < 0)  # monotone along the S


@pytest.mark.pybullet
def test_latent_spaces_figure(tmp_path, model, dataset, env):
    from elast_ompl.testing import RandomMLPModel
    out = rf.latent_spaces_figure(tmp_path / "latent.png",
                                  {"CPC": model, "random": RandomMLPModel()}, dataset, env,
                                  n_points=120)
    assert_picture(out)


@pytest.mark.pybullet
def test_tree_figure(tmp_path, model, env, reference):
    task = env.unwrapped.sample_task(np.random.default_rng(0), "hard")
    out = rf.tree_figure(tmp_path / "tree.png", model, env, task, p_sparse_values=(0.0, 0.78),
                         n_iter=600, reference=reference)
    assert_picture(out)


@pytest.mark.pybullet
@pytest.mark.ompl
def test_paths_figure(tmp_path, model, env, reference):
    from elast_ompl import ElastCfg, MPCCfg, run_episode
    cases = []
    for seed, difficulty, n_max in ((0, "easy", 12), (1, "hard", 4)):  # a success, a failure
        task = env.unwrapped.sample_task(np.random.default_rng(seed), difficulty)
        cfg = MPCCfg(n_replan=2, n_max=n_max, planner=ElastCfg(n_iter=500), seed=seed)
        ep = run_episode(env, model, task.goal_image, cfg, reset_options={"task": task})
        cases.append((task, ep))
    assert not cases[1][1].success
    out = rf.paths_figure(tmp_path / "paths.png", env, model, cases, title="test",
                          reference=reference)
    assert_picture(out)
    with pytest.raises(ValueError, match="dimensions"):
        rf.paths_figure(tmp_path / "bad.png", env, model, cases,
                        reference=(reference[0][:, :3], reference[1]))


def test_episodes_figure(tmp_path, model, env):
    """The per-task figure of the new task rows: frames and the first plan's tree, for any
    environment (images and latents only)."""
    from elast_ompl import ElastCfg, MPCCfg, run_episode
    rows = []
    for seed, difficulty, n_max in ((0, "easy", 12), (1, "hard", 4)):
        task = env.unwrapped.sample_task(np.random.default_rng(seed), difficulty)
        cfg = MPCCfg(n_replan=2, n_max=n_max, planner=ElastCfg(n_iter=500), seed=seed)
        ep = run_episode(env, model, task.goal_image, cfg, reset_options={"task": task})
        rows.append((f"case {seed}", task, ep))
    assert rows[0][2].observations and rows[0][2].plans[0].tree is not None
    assert_picture(rf.episodes_figure(tmp_path / "episodes.png", rows, title="test"))
