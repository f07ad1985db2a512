"""Plan with ELAST on your own environment and your own model.

    python examples/own_model.py            # a few seconds; prints the episode's outcome
    python examples/own_model.py --test     # a smaller dataset (the suite runs this)

What you bring, and what this example writes in a few lines each:

1. An environment with the gymnasium API whose observations are (64, 64, 3) uint8 images
   and whose ``info["success"]`` says when the goal is reached: ``DotEnv``, a dot that the
   action pushes across a plane.
2. Transitions from it (images, actions, next images): a random policy here.
3. A model that satisfies ``elast_ompl.LatentModel`` (encode, predict, log_density,
   propose_action, bind_context; the attributes latent_dim, action_dim, n_members,
   action_low, action_high, calibration): ``LinearModel``, fitted by least squares. Any
   model works, a torch one included: the planner only calls these methods, in batches of
   float32 numpy arrays.
4. Its calibration from your own transitions: ``elast_ompl.calibrate``.
5. ``elast_ompl.run_episode``: encode, plan with ELAST, act with the policy, replan.

It prints, for example::

    model: 3 members, d_avg 0.074, r_neigh 0.112
    episode: success in 15 steps, 2 plans (exact)
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

from elast_ompl import MPCCfg, calibrate, quiet_ompl, run_episode


class DotEnv(gym.Env):
    """A white dot on a dark 2 x 2 plane; the action (2,) in [-1, 1] moves it by 0.1 a
    unit. Success: within 0.08 of the goal."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, goal=(0.5, 0.5)):
        self.observation_space = gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.goal = np.asarray(goal, np.float64)
        self.pos = np.zeros(2)

    def image(self, pos) -> np.ndarray:
        yy, xx = np.mgrid[0:64, 0:64]
        cx, cy = (np.asarray(pos) + 1.0) * 31.5
        img = np.zeros((64, 64, 3), np.uint8)
        img[(xx - cx) ** 2 + (yy - cy) ** 2 <= 9.0] = 255
        return img

    def _info(self) -> dict:
        return {"success": bool(np.linalg.norm(self.pos - self.goal) <= 0.08)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = np.asarray((options or {}).get("start", (-0.5, -0.5)), np.float64)
        return self.image(self.pos), self._info()

    def step(self, action):
        self.pos = np.clip(self.pos + 0.1 * np.clip(action, -1, 1), -1.0, 1.0)
        info = self._info()
        return self.image(self.pos), 0.0, info["success"], False, info


def random_transitions(env: DotEnv, n: int, seed: int = 0):
    """(images, actions, next images) of a random policy, episodes of 20 steps."""
    rng = np.random.default_rng(seed)
    imgs, acts, nxt = [], [], []
    while len(acts) < n:
        obs, _ = env.reset(options={"start": rng.uniform(-0.9, 0.9, 2)})
        for _ in range(20):
            a = rng.uniform(-1, 1, 2).astype(np.float32)
            obs2, *_ = env.step(a)
            imgs.append(obs)
            acts.append(a)
            nxt.append(obs2)
            obs = obs2
    return np.array(imgs[:n]), np.array(acts[:n]), np.array(nxt[:n])


class LinearModel:
    """A LatentModel: the dot's centroid, lifted to 16-d by a fixed random map; dynamics
    z' = z + B_m a + c_m fitted by least squares on 3 bootstrap samples (the ensemble);
    the policy inverts the mean dynamics; the density scores how far z' lies from where
    some action could take z."""

    latent_dim, action_dim, n_members = 16, 2, 3

    def __init__(self, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.lift = np.linalg.qr(rng.normal(size=(16, 16)))[0][:, :2].astype(np.float32)
        self.action_low = -np.ones(2, np.float32)
        self.action_high = np.ones(2, np.float32)
        self.calibration = None  # set from data below

    def encode(self, images: np.ndarray) -> np.ndarray:
        w = images[..., 0].astype(np.float32)
        total = w.sum(axis=(1, 2)) + 1e-6
        grid = np.arange(64, dtype=np.float32)
        px = np.stack([(w.sum(1) * grid).sum(1) / total, (w.sum(2) * grid).sum(1) / total], 1)
        return (px / 31.5 - 1.0) @ self.lift.T

    def fit(self, z, a, z_next, seed: int = 0) -> LinearModel:
        rng = np.random.default_rng(seed)
        x = np.hstack([a, np.ones((len(a), 1), np.float32)])
        self.members = []
        for _ in range(self.n_members):
            i = rng.integers(0, len(z), len(z))
            self.members.append(np.linalg.lstsq(x[i], (z_next - z)[i], rcond=None)[0])
        mean = np.mean(self.members, axis=0)
        self.pinv = np.linalg.pinv(mean[:2])  # (D, 2): steps back to actions
        self.bias = mean[2]
        self.step_scale = float(np.linalg.norm(z_next - z, axis=1).std() + 1e-3)
        return self

    def predict(self, z, a):
        x = np.hstack([a, np.ones((len(a), 1), np.float32)])
        return np.stack([z + x @ w for w in self.members]).astype(np.float32)

    def propose_action(self, z, z_next):
        return np.clip((z_next - z - self.bias) @ self.pinv, -1, 1).astype(np.float32)

    def log_density(self, z, z_next):
        reach = self.predict(z, self.propose_action(z, z_next)).mean(0)
        return (-np.sum((z_next - reach) ** 2, 1) / self.step_scale ** 2).astype(np.float32)

    def bind_context(self, context_image):
        return self  # no context in this environment


def main(test: bool = False) -> dict:
    quiet_ompl("warn")  # OMPL logs from "debug": Info lines on every plan otherwise
    env = DotEnv(goal=(0.5, 0.5))
    images, actions, next_images = random_transitions(env, 2000 if test else 10000)
    model = LinearModel()
    z, z_next = model.encode(images), model.encode(next_images)
    model.fit(z, actions, z_next)
    model.calibration = calibrate(model, z, actions, z_next)
    print(f"model: {model.n_members} members, d_avg {model.calibration.d_avg:.3f}, "
          f"r_neigh {model.calibration.r_neigh:.3f}")
    goal_image = env.image(env.goal)
    cfg = MPCCfg(n_max=40, n_replan=10)
    cfg = cfg.replace(planner=cfg.planner.replace(n_iter=3000 if test else 5000))
    ep = run_episode(env, model, goal_image, cfg, reset_options={"start": (-0.5, -0.5)})
    status = ep.plans[0].status.value if ep.plans else "none"
    print(f"episode: {'success' if ep.success else 'failure'} in {ep.steps} steps, "
          f"{len(ep.plans)} plans ({status})")
    return {"success": ep.success, "steps": ep.steps}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--test", action="store_true", help="smaller dataset and budget")
    main(ap.parse_args().test)
