"""The shipped test helpers: the fake model, its environment, the protocol checker."""

import numpy as np
import pytest

from elast_ompl.protocols import Calibration, LatentModel
from elast_ompl.testing import (
    FakeLatentModel,
    PointMassEnv,
    PointMassWorld,
    RandomMLPModel,
    check_latent_model,
)


def test_fake_satisfies_the_protocol(fake):
    assert isinstance(fake, LatentModel)
    res = check_latent_model(fake)
    assert len(res.checks) > 20 and res.us_per_sample[64] > 0


def test_random_mlp_model_satisfies_the_protocol():
    check_latent_model(RandomMLPModel())


def test_encode_recovers_the_rendered_position(fake):
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 1, (50, 2))
    img = fake.render(p)
    assert img.shape == (50, 64, 64, 3) and img.dtype == np.uint8
    z = fake.encode(img)
    assert z.shape == (50, 16) and z.dtype == np.float32
    assert np.abs(fake.positions(z) - p).max() < 2e-3  # a 15th of a pixel
    assert np.allclose(fake.positions(fake.embed(p)), p, atol=1e-5)


def test_fake_dynamics_wall_and_density(fake):
    w = fake.world
    p = np.array([[-0.1, -0.5], [-0.2, -0.5], [-0.2, 0.6]])
    a = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]])
    q = w.dynamics(p, a)
    assert np.allclose(q[0], p[0])  # blocked: the step would enter the wall
    assert np.allclose(q[1], [-0.35, -0.5]) and np.allclose(q[2], [-0.05, 0.6])
    z, z2 = fake.embed(p), fake.embed(np.array([[0.05, -0.5], [-0.35, -0.5], [-0.05, 0.6]]))
    dens = fake.log_density(z, z2)
    thr = fake.calibration.log_density_thresholds[1]
    assert dens[0] < -50 and dens[1] >= thr and dens[2] >= thr
    # the ensemble mean ignores the wall: that is what the density must catch
    mean = fake.predict(z[:1], a[:1].astype(np.float32)).mean(axis=0)
    assert fake.wall_crossings(np.vstack([z[:1], mean])) == 1
    # inverse dynamics
    assert np.allclose(fake.propose_action(z[1:2], z2[1:2]), [[-1.0, 0.0]], atol=1e-5)


def test_member_spread_grows_outside_the_support(fake):
    z = fake.embed(np.array([[0.0, 0.0], [0.95, 0.0]]))
    var = fake.predict(z, np.zeros((2, 2), np.float32)).var(axis=0).mean(axis=1)
    assert var[1] > 10 * fake.calibration.variance_thresholds[99] > 10 * var[0] / 10


def test_calibration_is_sane(fake):
    cal = Calibration.from_any(fake.calibration)
    assert cal.d_avg == pytest.approx(0.108, rel=0.1)
    assert cal.r_neigh == pytest.approx(1.5 * cal.d_avg) and np.all(cal.z_low < cal.z_high)
    t = cal.log_density_thresholds
    assert t[1] <= t[2] <= t[3] <= t[5]


def test_env_follows_the_gymnasium_api(fake):
    env = PointMassEnv(start=(-0.3, 0.0), goal=(-0.3, 0.1), success_radius=0.05, max_steps=3)
    obs, info = env.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8 and not info["success"]
    obs, _reward, terminated, truncated, info = env.step(np.array([0.0, 0.7], np.float32))
    assert terminated and info["success"] and not truncated
    assert np.allclose(fake.positions(fake.encode(obs[None]))[0], [-0.3, 0.105], atol=2e-3)
    env.reset(options={"start": (0.5, 0.5), "goal": (0.9, 0.9)})
    for _ in range(3):
        *_, truncated, info = env.step(np.zeros(2))
    assert truncated and not info["success"]


class _Broken(FakeLatentModel):
    def __init__(self, flaw):
        self.flaw = None  # calibrate with the sound model, then break it
        super().__init__(n_calibration=2000)
        self.flaw = flaw

    def predict(self, z, a):
        out = super().predict(z, a)
        if self.flaw == "shape":
            return out[0]
        if self.flaw == "nan":
            out[:, -1] = np.nan
        if self.flaw == "dtype":
            return out.astype(np.float64)
        return out


@pytest.mark.parametrize("flaw,message", [("shape", "predict"), ("nan", "finite"),
                                          ("dtype", "float32")])
def test_checker_rejects_broken_models(flaw, message):
    with pytest.raises(AssertionError, match=message):
        check_latent_model(_Broken(flaw))


def test_checker_rejects_missing_thresholds_and_bad_bounds():
    m = FakeLatentModel(n_calibration=2000)
    cal = m.calibration
    m.calibration = Calibration(d_avg=cal.d_avg, z_low=cal.z_high, z_high=cal.z_low,
                                log_density_thresholds={1: -1.0},
                                variance_thresholds=cal.variance_thresholds)
    with pytest.raises(AssertionError) as e:
        check_latent_model(m)
    assert "tau_t=2" in str(e.value) and "z_low < z_high" in str(e.value)


def test_world_geometry():
    w = PointMassWorld()
    assert w.crosses_wall(np.array([[-0.5, 0.0]]), np.array([[0.5, 0.0]]))[0]
    assert not w.crosses_wall(np.array([[-0.5, 0.6]]), np.array([[0.5, 0.6]]))[0]
    assert not w.crosses_wall(np.array([[-0.5, 0.0]]), np.array([[-0.5, 0.3]]))[0]
    assert w.in_wall(np.array([[0.0, 0.0]]))[0] and not w.in_wall(np.array([[0.0, 0.5]]))[0]
