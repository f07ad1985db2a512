"""Test helpers shipped with the package: an analytic fake model, its environment, and a
protocol checker for any LatentModel.

* ``PointMassWorld``: a point mass in the square [-1, 1]^2 with a vertical wall at x = 0
  from the bottom edge up to y = 0.4 (the gap is above). Actions in [-1, 1]^2 move it by
  ``step`` * a; a move whose segment would cross the wall is blocked.
* ``FakeLatentModel``: a LatentModel for that world whose latent is a fixed orthonormal
  embedding of the position into D = 16 dimensions (configurable). Its ensemble mean is the
  true dynamics but ignores the wall (clipped to the square only); its density forbids any
  transition whose segment crosses the wall or that is longer than a step; its members
  spread apart outside the data's support (|x|, |y| <= 0.9, where its calibration data
  lies), so variance rejection keeps plans off the rim between the support and the
  square. It is calibrated from its own random transitions with the percentile rule of
  docs/METHOD.md section 3.
* ``ThinActionModel``: the fake model with a third action channel, a "grip" that must lie
  in a thin band (``GRIP_BAND``) for the point to move at all: the shape of a grasping
  task, where the useful actions are a thin set that uniform sampling rarely hits; its
  calibration data (like a data policy's) holds the grip in the band. ``BandProposal`` is
  an action proposal drawing from that data distribution.
* ``RandomMLPModel``: ELAST's network sizes with random weights, for timing.
* ``PointMassEnv``: the world behind the gymnasium API (image observations,
  ``info["success"]``), so MPC runs without a simulator.
* ``check_latent_model``: checks any model against ``elast_ompl.protocols.LatentModel``.
* ``FakeRSSMWorld``: a PlaNet-like world model whose RSSM is the point mass itself (for
  PlaNet's and LatCo's planners); ``FakeHTMMemory``: an HTM-like memory on it (for HTM's
  planner).

numpy only, except ``FakeRSSMWorld``, which imports torch when it is made; nothing here
imports gymnasium or ompl.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from elast_ompl.protocols import Calibration

__all__ = [
    "IMAGE_SHAPE",
    "FakeLatentModel",
    "ModelCheckResult",
    "PointMassEnv",
    "PointMassWorld",
    "RandomMLPModel",
    "ThinActionModel",
    "BandProposal",
    "BlindPolicyModel",
    "SlowStartModel",
    "calibration_from_transitions",
    "check_latent_model",
]

IMAGE_SHAPE = (64, 64, 3)
_PX_LO, _PX_HI = 4.0, 59.0  # pixel centres of x (or y) = -1 and +1: the dot never clips


# --- the world ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PointMassWorld:
    """Geometry and true dynamics of the point mass.

    Attributes:
        step: displacement per unit action.
        wall_x: (x0, x1) the wall's horizontal extent; wall_top: its top y (it starts at -1).
        support: the data's support, |x|, |y| <= support (random data is drawn there).
    """

    step: float = 0.15
    wall_x: tuple[float, float] = (-0.05, 0.05)
    wall_top: float = 0.4
    support: float = 0.9

    def in_wall(self, p: np.ndarray) -> np.ndarray:
        """p: (B, 2) -> (B,) bool, inside the (closed) wall rectangle."""
        x0, x1 = self.wall_x
        return (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] <= self.wall_top)

    def crosses_wall(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(B,) bool: the segment p -> q touches the wall rectangle (Liang-Barsky)."""
        x0, x1 = self.wall_x
        lo = np.array([x0, -1.0 - 1e-9])
        hi = np.array([x1, self.wall_top])
        d = q - p
        t0 = np.zeros(p.shape[0])
        t1 = np.ones(p.shape[0])
        ok = np.ones(p.shape[0], bool)
        for ax in range(2):
            da = d[:, ax]
            par = np.abs(da) < 1e-15
            ok &= ~(par & ((p[:, ax] < lo[ax]) | (p[:, ax] > hi[ax])))
            with np.errstate(divide="ignore", invalid="ignore"):
                ta = (lo[ax] - p[:, ax]) / da
                tb = (hi[ax] - p[:, ax]) / da
            tmin = np.where(par, -np.inf, np.minimum(ta, tb))
            tmax = np.where(par, np.inf, np.maximum(ta, tb))
            t0 = np.maximum(t0, tmin)
            t1 = np.minimum(t1, tmax)
        return ok & (t0 <= t1)

    def dynamics(self, p: np.ndarray, a: np.ndarray) -> np.ndarray:
        """True next positions: a move into or across the wall is blocked (stays put)."""
        q = np.clip(p + self.step * np.clip(a, -1.0, 1.0), -1.0, 1.0)
        blocked = self.crosses_wall(p, q)
        return np.where(blocked[:, None], p, q)

    def sample_free(self, rng: np.random.Generator, n: int, extent: float | None = None
                    ) -> np.ndarray:
        """n positions uniform in |x|, |y| <= extent (default: support), outside the wall."""
        e = self.support if extent is None else extent
        out = np.zeros((0, 2))
        while out.shape[0] < n:
            p = rng.uniform(-e, e, (2 * n, 2))
            out = np.vstack([out, p[~self.in_wall(p)]])
        return out[:n]

    def render(self, pos: np.ndarray) -> np.ndarray:
        """pos: (2,) or (B, 2) -> (64, 64, 3) or (B, 64, 64, 3) uint8.

        Red: a Gaussian dot at the position (sub-pixel exact); blue: the wall.
        """
        pos = np.asarray(pos, np.float64)
        single = pos.ndim == 1
        p = pos.reshape(-1, 2)
        px = _PX_LO + (p + 1.0) * 0.5 * (_PX_HI - _PX_LO)  # (B, 2) in pixel units: (col, row)
        grid = np.arange(64, dtype=np.float64)
        gx = np.exp(-0.5 * ((grid[None, :] - px[:, :1]) / 1.2) ** 2)  # (B, 64) over columns
        gy = np.exp(-0.5 * ((grid[None, :] - px[:, 1:]) / 1.2) ** 2)  # (B, 64) over rows
        gx[np.abs(grid[None, :] - px[:, :1]) > 4.0] = 0.0
        gy[np.abs(grid[None, :] - px[:, 1:]) > 4.0] = 0.0
        img = np.zeros((p.shape[0], 64, 64, 3), np.uint8)
        img[..., 0] = np.round(255.0 * gy[:, :, None] * gx[:, None, :]).astype(np.uint8)
        img[..., 2] = self._wall_mask()[None] * 120
        return img[0] if single else img

    def _wall_mask(self) -> np.ndarray:
        grid = np.arange(64)
        x = (grid - _PX_LO) / (_PX_HI - _PX_LO) * 2.0 - 1.0
        cols = (x >= self.wall_x[0]) & (x <= self.wall_x[1])
        rows = x <= self.wall_top
        return (rows[:, None] & cols[None, :]).astype(np.uint8)

    def positions_from_images(self, images: np.ndarray) -> np.ndarray:
        """Invert ``render``: the red dot's intensity centroid, (B, 64, 64, 3) -> (B, 2)."""
        w = images[..., 0].astype(np.float64)
        total = w.sum(axis=(1, 2))
        if np.any(total <= 0):
            raise ValueError("an image has no red dot: render it with PointMassWorld.render")
        grid = np.arange(64, dtype=np.float64)
        col = (w.sum(axis=1) * grid).sum(axis=1) / total
        row = (w.sum(axis=2) * grid).sum(axis=1) / total
        px = np.stack([col, row], axis=1)
        return (px - _PX_LO) / (_PX_HI - _PX_LO) * 2.0 - 1.0


def calibration_from_transitions(z: np.ndarray, z_next: np.ndarray, log_density: np.ndarray,
                                 variance: np.ndarray, margin: float = 0.05) -> Calibration:
    """``Calibration.from_transitions`` with the fake model's 5 % margin."""
    return Calibration.from_transitions(z, z_next, log_density, variance, margin)


# --- the fake model -----------------------------------------------------------------------
class FakeLatentModel:
    """An analytic LatentModel of ``PointMassWorld`` (see the module docstring).

    Args:
        latent_dim: D >= 3 (the embedding plane plus room for the member spread).
        n_members: ensemble members M.
        world: the geometry.
        n_calibration: random data transitions behind the calibration.
        seed: fixes the embedding and the calibration data.
        nan_after: testing aid: predict returns NaN once this many samples went through.
    """

    def __init__(self, latent_dim: int = 16, n_members: int = 3,
                 world: PointMassWorld = PointMassWorld(), n_calibration: int = 20000,
                 seed: int = 0, nan_after: int | None = None):
        if latent_dim < 3:
            raise ValueError("latent_dim must be at least 3")
        self.world = world
        self.latent_dim = int(latent_dim)
        self.action_dim = 2
        self.n_members = int(n_members)
        self.action_low = -np.ones(2, np.float32)
        self.action_high = np.ones(2, np.float32)
        rng = np.random.default_rng(seed)
        q, _ = np.linalg.qr(rng.normal(size=(latent_dim, latent_dim)))
        self._embed = q[:, :2].astype(np.float32)  # (D, 2) orthonormal columns
        self._offset = rng.normal(0.0, 0.3, latent_dim).astype(np.float32)
        # member offsets: orthogonal to the plane, summing to zero, mean-over-dims variance 1
        if n_members > 1:
            u = rng.normal(size=(n_members, latent_dim - 2)) @ q[:, 2:].T
            u -= u.mean(axis=0)
            u /= np.sqrt(u.var(axis=0).mean())
        else:
            u = np.zeros((1, latent_dim))
        self._members = u.astype(np.float32)  # (M, D)
        self.max_step = world.step * np.sqrt(2.0)
        self.nan_after = nan_after
        self.n_predicted = 0
        self.calibration = self._calibrate(rng, n_calibration)

    # geometry <-> latent
    def embed(self, p: np.ndarray) -> np.ndarray:
        """(B, 2) positions -> (B, D) float32 latents."""
        return (np.asarray(p, np.float32) @ self._embed.T + self._offset).astype(np.float32)

    def positions(self, z: np.ndarray) -> np.ndarray:
        """(B, D) latents -> (B, 2) positions (orthogonal projection onto the plane)."""
        return ((np.asarray(z, np.float32) - self._offset) @ self._embed).astype(np.float64)

    def render(self, pos: np.ndarray) -> np.ndarray:
        return self.world.render(pos)

    def wall_crossings(self, latents: np.ndarray) -> int:
        """Segments of a latent path whose true 2-D positions touch the wall."""
        p = self.positions(latents)
        if len(p) < 2:
            return 0
        return int(self.world.crosses_wall(p[:-1], p[1:]).sum())

    def spread(self, p: np.ndarray) -> np.ndarray:
        """(B,) member spread: small on the data's support, growing over the rim."""
        r = np.abs(p).max(axis=1)
        return 0.01 + 0.005 * r + 2.0 * np.maximum(r - self.world.support, 0.0)

    # protocol
    def encode(self, images: np.ndarray) -> np.ndarray:
        images = np.asarray(images)
        if images.ndim != 4 or images.shape[1:] != IMAGE_SHAPE or images.dtype != np.uint8:
            raise ValueError(f"images must be (B, 64, 64, 3) uint8, got {images.shape} "
                             f"{images.dtype}")
        return self.embed(self.world.positions_from_images(images))

    def predict(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        p = self.positions(z)
        q = np.clip(p + self.world.step * np.clip(np.asarray(a, np.float64), -1.0, 1.0),
                    -1.0, 1.0)
        mean = self.embed(q)
        s = self.spread(q).astype(np.float32)
        out = mean[None] + s[None, :, None] * self._members[:, None, :]
        self.n_predicted += z.shape[0]
        if self.nan_after is not None and self.n_predicted > self.nan_after:
            out[:] = np.nan
        return out.astype(np.float32)

    def predict_mean_vjp(self, z: np.ndarray, a: np.ndarray,
                         g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact VJP of the ensemble mean (the members' offsets cancel in the mean)."""
        p = self.positions(z)
        a = np.asarray(a, np.float64)
        inner = p + self.world.step * np.clip(a, -1.0, 1.0)
        gp = (np.asarray(g, np.float64) @ self._embed) * (np.abs(inner) < 1.0)
        gz = gp @ self._embed.T
        ga = gp * self.world.step * (np.abs(a) < 1.0)
        return gz.astype(np.float32), ga.astype(np.float32)

    def log_density(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        z, z_next = np.asarray(z, np.float32), np.asarray(z_next, np.float32)
        p, q = self.positions(z), self.positions(z_next)
        off = (np.linalg.norm(z_next - self.embed(q), axis=1)
               + np.linalg.norm(z - self.embed(p), axis=1))
        step = np.linalg.norm(q - p, axis=1)
        score = -((step / self.max_step) ** 2) - (off / 0.01) ** 2
        bad = self.world.crosses_wall(p, q) | (step > self.max_step * 1.001)
        return np.where(bad, -100.0, score).astype(np.float32)

    def propose_action(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        d = self.positions(z_next) - self.positions(z)
        return np.clip(d / self.world.step, -1.0, 1.0).astype(np.float32)

    def bind_context(self, context_image: np.ndarray | None) -> FakeLatentModel:
        if context_image is not None:
            raise ValueError("FakeLatentModel takes no context image; pass None")
        return self

    def _calibrate(self, rng: np.random.Generator, n: int) -> Calibration:
        # the data: random steps that stay within the support (a random policy's coverage)
        p = self.world.sample_free(rng, 2 * n)
        a = rng.uniform(-1.0, 1.0, (2 * n, 2))
        q = self.world.dynamics(p, a)
        inside = np.abs(q).max(axis=1) <= self.world.support
        p, a, q = p[inside][:n], a[inside][:n], q[inside][:n]
        z, z_next = self.embed(p), self.embed(q)
        members = self.predict(z, a)
        self.n_predicted = 0
        var = members.var(axis=0).mean(axis=1)
        return calibration_from_transitions(z, z_next, self.log_density(z, z_next), var)


class ThinActionModel(FakeLatentModel):
    """``FakeLatentModel`` with actions (dx, dy, grip) in [-1, 1]^3: the point moves by
    ``step`` * (dx, dy) only while the grip lies in ``GRIP_BAND`` (5 % of its range), and
    stays put otherwise. The calibration data hold the grip in the band (a data policy's
    actions, not uniform ones), so d_avg is the length of a real move."""

    GRIP_BAND = (0.75, 0.85)
    #: a query 1.5 apart on the wall's left side (start, goal positions)
    QUERY = ((-0.8, -0.8), (-0.8, 0.7))

    def __init__(self, latent_dim: int = 16, n_members: int = 3,
                 world: PointMassWorld = PointMassWorld(), n_calibration: int = 20000,
                 seed: int = 0):
        super().__init__(latent_dim, n_members, world, n_calibration, seed)
        self.action_dim = 3
        self.action_low = -np.ones(3, np.float32)
        self.action_high = np.ones(3, np.float32)

    def query(self) -> tuple[np.ndarray, np.ndarray]:
        """(z_start, z_goal) of ``QUERY``: (D,) float32 each."""
        z = self.embed(np.asarray(self.QUERY, np.float64))
        return z[0], z[1]

    def gripping(self, a: np.ndarray) -> np.ndarray:
        g = np.asarray(a)[:, 2]
        return (g >= self.GRIP_BAND[0]) & (g <= self.GRIP_BAND[1])

    def data_actions(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n actions of the data policy: a uniform direction, the grip in the band."""
        a = rng.uniform(-1.0, 1.0, (n, 3))
        a[:, 2] = rng.uniform(*self.GRIP_BAND, n)
        return a.astype(np.float32)

    def predict(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, np.float64)
        move = np.where(self.gripping(a)[:, None], a[:, :2], 0.0)
        return super().predict(z, move)

    def predict_mean_vjp(self, z, a, g):
        raise NotImplementedError("ThinActionModel has no gradient (the band is a step)")

    def propose_action(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        d = super().propose_action(z, z_next)
        grip = np.full((d.shape[0], 1), np.mean(self.GRIP_BAND), np.float32)
        return np.concatenate([d, grip], axis=1)

    def _calibrate(self, rng: np.random.Generator, n: int) -> Calibration:
        p = self.world.sample_free(rng, 2 * n)
        a = self.data_actions(rng, 2 * n)
        q = self.world.dynamics(p, a[:, :2])
        inside = np.abs(q).max(axis=1) <= self.world.support
        p, a, q = p[inside][:n], a[inside][:n], q[inside][:n]
        z, z_next = self.embed(p), self.embed(q)
        self.action_dim = 3  # predict reads the grip before __init__ has set it
        members = self.predict(z, a)
        self.n_predicted = 0
        var = members.var(axis=0).mean(axis=1)
        return calibration_from_transitions(z, z_next, self.log_density(z, z_next), var)


class SlowStartModel(FakeLatentModel):
    """``FakeLatentModel`` whose steps are ``SLOW`` times as long below ``SLOW_BELOW`` in y,
    where ``QUERY`` starts: the latent is compressed where the task starts (Button's hand),
    while the calibration data's d_avg is set by the normal steps elsewhere. One step from
    the start moves less than r_discard, so one-step expansions are all discarded; held
    ones (``ElastCfg.max_duration`` > 1) get out."""

    SLOW = 0.2
    SLOW_BELOW = -0.45
    QUERY = ((-0.8, -0.8), (-0.8, 0.7))

    def query(self) -> tuple[np.ndarray, np.ndarray]:
        """(z_start, z_goal) of ``QUERY``: (D,) float32 each."""
        z = self.embed(np.asarray(self.QUERY, np.float64))
        return z[0], z[1]

    def speed(self, p: np.ndarray) -> np.ndarray:
        """(B,) step length factor at positions (B, 2)."""
        return np.where(p[:, 1] < self.SLOW_BELOW, self.SLOW, 1.0)

    def predict(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, np.float64) * self.speed(self.positions(z))[:, None]
        return super().predict(z, a)

    def propose_action(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        d = super().propose_action(z, z_next) / self.speed(self.positions(z))[:, None]
        return np.clip(d, -1.0, 1.0).astype(np.float32)


class BlindPolicyModel(FakeLatentModel):
    """``FakeLatentModel`` whose one-step policy knows nothing (it always proposes the
    centre of the action box), as where actions cannot be told apart from observed steps
    (Button's lagging hand): the dynamics are exact, so the plan's own actions work where
    the policy's do not (``MPCCfg.executor``)."""

    def propose_action(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        return np.zeros((np.asarray(z).shape[0], self.action_dim), np.float32)


class BandProposal:
    """An action proposal for ``ThinActionModel``: its data policy's distribution (the
    state and goal are not read)."""

    goal_conditioned = True

    def __init__(self, model: ThinActionModel):
        self._model = model

    def transform(self, z: np.ndarray, noise: np.ndarray,
                  z_goal: np.ndarray | None = None) -> np.ndarray:
        """A uniform direction and a grip in the band, from uniform noise (B, 7)."""
        noise = np.asarray(noise, np.float64)
        lo, hi = self._model.GRIP_BAND
        return np.concatenate([2.0 * noise[:, 1:3] - 1.0, lo + (hi - lo) * noise[:, 3:4]],
                              axis=1).astype(np.float32)

    def inverse(self, z: np.ndarray, actions: np.ndarray,
                z_goal: np.ndarray | None = None) -> np.ndarray:
        lo, hi = self._model.GRIP_BAND
        a = np.asarray(actions, np.float64)
        u = np.full((a.shape[0], 7), 0.5)
        u[:, 1:3] = (a[:, :2] + 1.0) / 2.0
        u[:, 3] = np.clip((a[:, 2] - lo) / (hi - lo), 0.0, 1.0)
        return u


class RandomMLPModel:
    """A LatentModel of ELAST's network sizes with random weights, for timing only.

    Three dynamics members 18 -> 64 -> 64 -> 64 -> 16 (LeakyReLU, residual: z' = z + f),
    a density MLP 32 -> 64 -> 64 -> 64 -> 1 and a policy 32 -> 64 -> 64 -> 64 -> 2, all in
    float32 numpy like the trained model's hot calls (what they cost one sample at a time
    and batched: docs/SPEED.md, "Prototype measurements"). Calibrated on its own random
    transitions.
    ``encode`` is a fixed random projection of the image.
    """

    def __init__(self, latent_dim: int = 16, action_dim: int = 2, n_members: int = 3,
                 hidden: int = 64, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.latent_dim, self.action_dim, self.n_members = latent_dim, action_dim, n_members
        self.action_low = -np.ones(action_dim, np.float32)
        self.action_high = np.ones(action_dim, np.float32)

        def layers(sizes, members=None):
            out = []
            for i, o in itertools.pairwise(sizes):
                shape = (i, o) if members is None else (members, i, o)
                w = rng.normal(0.0, 1.0 / np.sqrt(i), shape).astype(np.float32)
                b = np.zeros((o,) if members is None else (members, 1, o), np.float32)
                out.append((w, b))
            return out

        d, a, h = latent_dim, action_dim, hidden
        self._dyn = layers([d + a, h, h, h, d], members=n_members)
        self._dens = layers([2 * d, h, h, h, 1])
        self._pol = layers([2 * d, h, h, h, a])
        self._enc = rng.normal(0, 1e-3, (64 * 64 * 3, d)).astype(np.float32)
        self.calibration = self._calibrate(rng)

    @staticmethod
    def _mlp(x: np.ndarray, layers) -> np.ndarray:
        for k, (w, b) in enumerate(layers):
            x = np.matmul(x, w) + b
            if k < len(layers) - 1:
                x = np.maximum(x, 0.2 * x)
        return x

    def encode(self, images: np.ndarray) -> np.ndarray:
        x = np.asarray(images, np.float32).reshape(len(images), -1) / 255.0
        return (x @ self._enc).astype(np.float32)

    def predict(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        x = np.concatenate([z, a], axis=1).astype(np.float32)
        return (z[None] + 0.1 * self._mlp(x, self._dyn)).astype(np.float32)

    def log_density(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        x = np.concatenate([z, z_next - z], axis=1).astype(np.float32)
        return self._mlp(x, self._dens)[:, 0].astype(np.float32)

    def propose_action(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        x = np.concatenate([z, z_next - z], axis=1).astype(np.float32)
        return np.tanh(self._mlp(x, self._pol)).astype(np.float32)

    def bind_context(self, context_image: np.ndarray | None) -> RandomMLPModel:
        return self

    def _calibrate(self, rng: np.random.Generator, n: int = 4096) -> Calibration:
        z = rng.normal(0, 1, (n, self.latent_dim)).astype(np.float32)
        a = rng.uniform(-1, 1, (n, self.action_dim)).astype(np.float32)
        out = self.predict(z, a)
        z_next = out.mean(axis=0)
        cal = calibration_from_transitions(z, z_next, self.log_density(z, z_next),
                                           out.var(axis=0).mean(axis=1), margin=0.5)
        return cal


# --- the environment ----------------------------------------------------------------------
class PointMassEnv:
    """``PointMassWorld`` behind the gymnasium API (reset/step, 5-tuple), numpy only.

    Observations are (64, 64, 3) uint8 renders. ``info`` has "pos" and "success" (the point
    is within ``success_radius`` of the goal). ``terminated`` on success, ``truncated``
    after ``max_steps``.

    Args:
        start, goal: (2,) positions; reset(options={"start": ..., "goal": ...}) overrides.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"]}

    def __init__(self, start=(-0.6, -0.6), goal=(0.6, -0.6),
                 world: PointMassWorld = PointMassWorld(),
                 success_radius: float = 0.06, max_steps: int = 200):
        self.world = world
        self.start = np.asarray(start, np.float64)
        self.goal = np.asarray(goal, np.float64)
        self.success_radius = float(success_radius)
        self.max_steps = int(max_steps)
        self.action_low = -np.ones(2, np.float32)
        self.action_high = np.ones(2, np.float32)
        self.pos = self.start.copy()
        self.t = 0

    def goal_image(self) -> np.ndarray:
        return self.world.render(self.goal)

    def render(self) -> np.ndarray:
        return self.world.render(self.pos)

    def _info(self) -> dict:
        dist = float(np.linalg.norm(self.pos - self.goal))
        return {"pos": self.pos.copy(), "goal_distance": dist,
                "success": dist <= self.success_radius}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = options or {}
        if "start" in options:
            self.start = np.asarray(options["start"], np.float64)
        if "goal" in options:
            self.goal = np.asarray(options["goal"], np.float64)
        self.pos = self.start.copy()
        self.t = 0
        return self.render(), self._info()

    def step(self, action):
        a = np.asarray(action, np.float64).reshape(1, 2)
        self.pos = self.world.dynamics(self.pos[None], a)[0]
        self.t += 1
        info = self._info()
        return (self.render(), -info["goal_distance"], bool(info["success"]),
                self.t >= self.max_steps, info)

    def close(self) -> None:
        pass


# --- the protocol checker -----------------------------------------------------------------
@dataclass
class ModelCheckResult:
    """What ``check_latent_model`` verified.

    Attributes:
        checks: the checks that passed, one line each.
        us_per_sample: predict + log_density cost per sample, by batch size.
    """

    checks: list[str] = field(default_factory=list)
    us_per_sample: dict[int, float] = field(default_factory=dict)


def check_latent_model(model, n: int = 16, context_image: np.ndarray | None = None,
                       seed: int = 0) -> ModelCheckResult:
    """Check a model against ``elast_ompl.protocols.LatentModel``.

    Attributes, the shapes and dtypes of every call for batch sizes 1, 3 and ``n``,
    determinism, agreement across batch sizes, finite outputs, and the calibration
    (d_avg > 0, z_low < z_high, a threshold for every tau_t in {1, 2, 3, 5} and tau_e in
    {95, 98, 99}).

    Args:
        model: the model; a context model is bound with ``context_image`` first.

    Raises:
        AssertionError listing every failed check.
    """
    ck = _Checks()
    try:
        model = model.bind_context(context_image)
    except Exception as e:  # noqa: BLE001 - reported, not hidden
        ck.check(False, f"bind_context({'None' if context_image is None else 'image'}) raised "
                        f"{type(e).__name__}: {e}")
        return ck.finish()
    if not _check_attributes(model, ck):
        return ck.finish()
    cal = _check_calibration(model, ck)
    if cal is None or ck.failures:
        return ck.finish()
    rng = np.random.default_rng(seed)
    sizes = sorted({1, 3, int(n)})
    z, act = _check_calls(model, ck, cal, sizes, rng)
    if not ck.failures:
        ck.res.us_per_sample.update(_time_calls(model, z, act))
    return ck.finish()


class _Checks:
    """The checks ``check_latent_model`` passed and those it failed."""

    def __init__(self):
        self.res = ModelCheckResult()
        self.failures: list[str] = []

    def check(self, cond: bool, what: str) -> bool:
        (self.res.checks if cond else self.failures).append(what)
        return cond

    def finish(self) -> ModelCheckResult:
        if self.failures:
            raise AssertionError("the model does not satisfy the LatentModel protocol:\n  - "
                                 + "\n  - ".join(self.failures))
        return self.res


def _check_attributes(model, ck: _Checks) -> bool:
    """The sizes and the action box; False when a size is missing (nothing else can be
    checked then)."""
    for name in ("latent_dim", "action_dim", "n_members"):
        v = getattr(model, name, None)
        ck.check(isinstance(v, (int, np.integer)) and v > 0,
                 f"{name} is a positive int (got {v!r})")
    if ck.failures:
        return False
    a_dim = int(model.action_dim)
    lo, hi = getattr(model, "action_low", None), getattr(model, "action_high", None)
    ok = (isinstance(lo, np.ndarray) and isinstance(hi, np.ndarray) and lo.shape == (a_dim,)
          and hi.shape == (a_dim,) and lo.dtype == np.float32 and hi.dtype == np.float32)
    if ck.check(ok, f"action_low/action_high are ({a_dim},) float32 arrays"):
        ck.check(bool(np.all(lo < hi)), "action_low < action_high")
    return True


def _check_calibration(model, ck: _Checks) -> Calibration | None:
    """The calibration record (None when it is none)."""
    d = int(model.latent_dim)
    try:
        cal = Calibration.from_any(model.calibration)
    except Exception as e:  # noqa: BLE001
        ck.check(False, f"calibration is a calibration record ({type(e).__name__}: {e})")
        return None
    ck.check(np.isfinite(cal.d_avg) and cal.d_avg > 0, f"calibration.d_avg > 0 (got {cal.d_avg})")
    zl, zh = np.asarray(cal.z_low), np.asarray(cal.z_high)
    if ck.check(zl.shape == (d,) and zh.shape == (d,), f"z_low and z_high have shape ({d},)"):
        ck.check(bool(np.all(zl < zh)), "z_low < z_high in every dimension")
    for t in (1, 2, 3, 5):
        v = cal.log_density_thresholds.get(t)
        ck.check(v is not None and np.isfinite(v), f"log-density threshold for tau_t={t}")
    for t in (95, 98, 99):
        v = cal.variance_thresholds.get(t)
        ck.check(v is not None and np.isfinite(v) and v >= 0,
                 f"variance threshold for tau_e={t}")
    return cal


def _check_calls(model, ck: _Checks, cal: Calibration, sizes: list[int],
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Every call at every batch size: shape, dtype, finite, deterministic, and the same
    first row at batch 1 as in the largest batch. Returns the random latents and actions
    the calls were made on."""
    d, a_dim, m = int(model.latent_dim), int(model.action_dim), int(model.n_members)
    bmax = sizes[-1]
    img = rng.integers(0, 256, (bmax,) + IMAGE_SHAPE, dtype=np.uint8)
    z = rng.uniform(np.asarray(cal.z_low), np.asarray(cal.z_high), (bmax, d)).astype(np.float32)
    z2 = (z + rng.normal(0, cal.d_avg, (bmax, d))).astype(np.float32)
    act = rng.uniform(model.action_low, model.action_high, (bmax, a_dim)).astype(np.float32)
    calls = {
        "encode": (lambda b: model.encode(img[:b]), lambda b: (b, d)),
        "predict": (lambda b: model.predict(z[:b], act[:b]), lambda b: (m, b, d)),
        "log_density": (lambda b: model.log_density(z[:b], z2[:b]), lambda b: (b,)),
        "propose_action": (lambda b: model.propose_action(z[:b], z2[:b]), lambda b: (b, a_dim)),
    }
    for name, (call, shape) in calls.items():
        full = _check_call(ck, name, call, shape, sizes)
        if full is not None and not ck.failures:
            first = np.asarray(call(1))
            ref = full[:, :1] if name == "predict" else full[:1]
            ck.check(np.allclose(first, ref, rtol=1e-4, atol=1e-4),
                     f"{name} gives the same row for batch 1 and batch {bmax}")
    return z, act


def _check_call(ck: _Checks, name: str, call, shape, sizes: list[int]) -> np.ndarray | None:
    """One call at every batch size; its output at the largest (None if a check failed
    before it)."""
    full = None
    for b in sizes:
        try:
            out, again = call(b), call(b)
        except Exception as e:  # noqa: BLE001
            ck.check(False, f"{name} with batch {b} raised {type(e).__name__}: {e}")
            break
        out, again = np.asarray(out), np.asarray(again)
        if not ck.check(out.shape == shape(b) and out.dtype == np.float32,
                        f"{name}(batch {b}) -> {shape(b)} float32 (got {out.shape} {out.dtype})"):
            break
        if not ck.check(bool(np.isfinite(out).all()),
                        f"{name}(batch {b}) is finite (no NaN/inf)"):
            break
        ck.check(np.array_equal(out, again), f"{name}(batch {b}) is deterministic")
        if b == sizes[-1]:
            full = out
    return full


def _time_calls(model, z: np.ndarray, act: np.ndarray, reps: int = 20) -> dict[int, float]:
    """predict + log_density microseconds per sample at batch sizes 1 and 64."""
    out = {}
    for b in (1, 64):
        zb = np.repeat(z[:1], b, 0)
        ab = np.repeat(act[:1], b, 0)
        t0 = time.perf_counter()
        for _ in range(reps):
            model.predict(zb, ab)
            model.log_density(zb, zb)
        out[b] = (time.perf_counter() - t0) / reps / b * 1e6
    return out


class FakeRSSMWorld:
    """A PlaNet-like world model whose RSSM is the point mass itself, for tests of the
    planners on it (``elast_ompl.baselines.planet``): the deterministic state h is the
    position (the prior moves it by ``step * a``, no wall), the stochastic state one zero,
    the reward the negative distance of h to the goal's position; images are
    ``PointMassWorld`` renders, read back with ``positions_from_images``. Torch is
    imported on construction."""

    kind = "planet"

    def __init__(self, world: PointMassWorld = PointMassWorld()):
        import torch
        self._torch, self.world = torch, world
        self.action_low = -np.ones(2, np.float32)
        self.action_high = np.ones(2, np.float32)
        self.action_dim, self.has_context = 2, False
        self.net = _FakeRSSMNet(world.step, torch)
        self.observed_actions: list = []  # every ``observe`` call's action, in order

    def initial(self):
        t = self._torch
        return t.zeros(1, 2), t.zeros(1, 1)

    def embed(self, image: np.ndarray, context=None):
        p = self.world.positions_from_images(np.asarray(image)[None])
        return self._torch.from_numpy(p.astype(np.float32))

    def goal(self, image: np.ndarray, context=None):
        return self.embed(image)

    def observe(self, state, action, image, context=None):
        self.observed_actions.append(None if action is None else np.array(action))
        return self.embed(image), self._torch.zeros(1, 1)

    def decode(self, feat) -> np.ndarray:
        return self.world.render(np.asarray(feat[:, :2].detach().numpy(), np.float64))


class _FakeRSSMNet:
    def __init__(self, step: float, torch):
        self.step, self.torch = step, torch

    def prior(self, state, action, sample: bool = False):
        h, s = state
        h = self.torch.clamp(h + self.step * self.torch.clamp(action, -1, 1), -1, 1)
        mean = self.torch.zeros_like(s)
        return (h, mean), mean, mean + 1.0

    def reward(self, feat, goal):
        return -self.torch.linalg.norm(feat[:, :2] - goal[:, :2], dim=-1)


class FakeHTMMemory:
    """An HTM-like memory on the point mass, for tests of the HTM planner: hallucinations
    are renders of uniform positions, the connectivity score of two images is
    ``-(distance / world.step)^2`` between their positions (edges up to two steps apart,
    one step is "near"; the wall is not seen), the inverse model steers straight at the
    target's position."""

    kind = "htm"

    def __init__(self, world: PointMassWorld = PointMassWorld()):
        self.world = world
        self.action_low = -np.ones(2, np.float32)
        self.action_high = np.ones(2, np.float32)
        self.edge_logit, self.near_logit = -4.0, -1.0
        self.has_context = False

    def hallucinate(self, n: int, context, seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        return self.world.render(rng.uniform(-0.95, 0.95, (n, 2)))

    def embed(self, images: np.ndarray, context=None) -> np.ndarray:
        return self.world.positions_from_images(np.asarray(images))

    def logits(self, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(e1[:, None] - e2[None], axis=-1)
        return -(d / self.world.step) ** 2

    def act(self, image: np.ndarray, target: np.ndarray, context=None) -> np.ndarray:
        p, q = self.embed(np.stack([image, target]))
        return np.clip((q - p) / self.world.step, -1, 1).astype(np.float32)
