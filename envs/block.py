"""The planar block environments of the ELAST appendix B: BlockS, BlockAsym, BlockParam and
BlockParam8 (appendix D.7), simulated in PyBullet and observed as 64x64 RGB images.

All four share one design (docs/ENVIRONMENTS.md gives the reasons and the measurements):

- workspace ``[-2, 2]^2`` (units are arbitrary, "workspace units"); the image shows exactly it,
  16 px per unit; the boundary walls lie just outside;
- the block: an axis-aligned 0.3 x 0.3 square (4.8 px), on two prismatic joints (x, y) of a
  fixed base, so its orientation and height never change; velocity-controlled motors;
  frictionless contacts with static box walls; no gravity;
- action ``a`` in ``[-1, 1]^2``: the block velocity ``a * max_speed`` per axis for one control
  step of 0.1 s (0.25 units = 4 px at ``|a_i| = 1``), simulated in 24 PyBullet substeps;
- observation: the scene rasterised in numpy (the same geometry as PyBullet's own camera,
  see ``pybullet_image``), obstacles at the pixel centres, the block anti-aliased by pixel
  coverage so sub-pixel motion shows; background light grey, walls dark blue, block red;
- success: the true block position within ``goal_tol`` = 0.2 of the goal (terminated=True);
  truncation at the appendix Table 6 limit; reward ``-||pos - goal||``.

Every ``reset`` rebuilds the PyBullet world, so an episode depends only on its task and its
actions, never on what the env simulated before.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pybullet as p

# Task, BACKGROUND_RGB, OBSTACLE_RGB and LABEL_BACKGROUND are re-exported ("X as X"): they
# were defined here before the planar-scene base; Task lives in envs/base.py now, the
# colours and labels of every planar scene in envs/planar.py.
from envs.base import Task as Task
from envs.geometry import (
    ConfigGrid,
    OneWay,
    block_coverage,
    block_pixel_slices,
    is_free,
    segment_is_free,
)
from envs.planar import BACKGROUND_RGB as BACKGROUND_RGB
from envs.planar import CONTROLLED_RGB, LABEL_OBSTACLE, Scene, SlidingBodyEnv
from envs.planar import LABEL_BACKGROUND as LABEL_BACKGROUND
from envs.planar import OBSTACLE_RGB as OBSTACLE_RGB

logger = logging.getLogger(__name__)

BLOCK_RGB = CONTROLLED_RGB
LABEL_BLOCK = 2  # render_labels: 0 background, 1 obstacle (envs.planar), 2 the block


@dataclass(frozen=True)
class BlockCfg:
    """Physical, task and rendering constants shared by the block environments.

    Lengths are workspace units (the workspace is ``[-half_size, half_size]^2``).
    """

    half_size: float = 2.0
    """Half the workspace side. The image always shows the whole workspace."""
    block_half: float = 0.15
    """Half the block side: 0.15 -> 4.8 px at 64 px. Smaller than ~0.1 (3 px) and the block
    blurs into a dot the encoder barely sees; larger than ~0.25 and the S-corridor gaps close."""
    max_speed: float = 2.5
    """Block speed per axis at ``|a_i| = 1`` (units/s): 0.25 units (4 px) per 0.1 s step.
    Too small and the planner's tree must be very deep: at 0.15 units a step a hard BlockS
    case is about 70 random-action edges deep and ELAST's appendix budget of 10000
    iterations covered only two of the three corridors (docs/ENVIRONMENTS.md); too large and
    one step jumps a block width or more (the latent dynamics get coarse, goals overshot)."""
    control_dt: float = 0.1
    """Seconds per env step."""
    substeps: int = 24
    """PyBullet steps per env step. Contacts are found only once shapes overlap, so a block
    can sink about ``max_speed * control_dt / substeps`` (0.01 units, 0.17 px) into a wall
    before it is pushed out; fewer substeps, deeper; more, slower (about 0.35 ms/step at 24)."""
    motor_force: float = 1000.0
    """Joint motor force limit: enough to reach the commanded velocity in one substep."""
    goal_tol: float = 0.2
    """Success radius around the goal (3.2 px, 2/3 of a block width, 0.8 of a max step per
    axis): larger and a goal no longer pins the block down; much smaller than a step and a
    controller has to creep to hit it."""
    max_steps: int | None = None
    """Truncation limit; None takes the environment's appendix Table 6 value."""
    image_size: int = 64
    """Observation height and width in pixels."""
    grid_cells: int = 128
    """Cells per side of the configuration-space grid behind ``geodesic_distance`` and
    ``free_space_mask`` (1/32 unit): coarser and thin gaps vanish; finer and each distance
    field costs more (2.5 ms at 128)."""
    solvable_fraction: float = 0.8
    """Test cases (other than "easy") are kept only if their geodesic length is at most this
    fraction of ``default_max_steps * max_step`` (the env's Table 6 limit, whatever
    ``max_steps`` says), so each one is solvable within the step limit."""

    @property
    def max_step(self) -> float:
        """Largest displacement per axis in one env step (units)."""
        return self.max_speed * self.control_dt


class BlockEnv(SlidingBodyEnv):
    """Base class of the block environments; subclasses define the scene and the test cases.

    The position is the block's (x, y); the ``PlanarSceneEnv`` API (reset options, test
    cases, geodesics) holds. BlockAsym's ``one_way`` stream also drives the block: inside
    it the velocity component against the flow is removed and a ``drift`` along it added.
    """

    cfg_class: ClassVar[type] = BlockCfg
    drift: ClassVar[float] = 0.0  # flow speed inside ``one_way``, as a fraction of max_speed
    position_noun: ClassVar[str] = "block position"

    # -- the block in its scene ------------------------------------------------------------
    def _free(self, points: np.ndarray, scene: Scene) -> np.ndarray:
        return is_free(points, scene.obstacles, self.cfg.half_size, self.cfg.block_half)

    def _segment_free(self, a: np.ndarray, b: np.ndarray, scene: Scene) -> bool:
        return segment_is_free(a, b, scene.obstacles, self.cfg.half_size, self.cfg.block_half)

    def _position_box(self) -> tuple[Any, Any]:
        H, h = self.cfg.half_size, self.cfg.block_half
        return -H + h, H - h

    def _make_grid(self, obstacles: np.ndarray) -> ConfigGrid:
        return ConfigGrid(obstacles, self.cfg.half_size, self.cfg.block_half,
                          self.cfg.grid_cells, one_way=self.one_way)

    # -- physics ------------------------------------------------------------------------
    def _body_shapes(self) -> tuple[int, int]:
        """The block's box: collision and visual shape ids (visual -1 without visuals)."""
        cid, h = self._client, self.cfg.block_half
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[h, h, 0.15], physicsClientId=cid)
        vis = (p.createVisualShape(p.GEOM_BOX, halfExtents=[h, h, 0.15],
                                   rgbaColor=[c / 255 for c in BLOCK_RGB] + [1],
                                   physicsClientId=cid) if self._visuals else -1)
        return col, vis

    def _velocity(self, pos: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Commanded velocity after the environment's flow: inside ``one_way`` the component
        against the flow is removed and a drift along it added."""
        if self.one_way is None or not self.one_way.contains(pos)[0]:
            return v
        d = np.asarray(self.one_way.direction, dtype=np.float64)
        along = float(v @ d)
        return v - min(along, 0.0) * d + self.drift * self.cfg.max_speed * d

    # -- state and images ----------------------------------------------------------------
    def render_state(self, pos: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """The observation with the block at ``pos`` (2,) in ``context`` (None: current).

        Returns (64, 64, 3) uint8. Pure: does not touch the simulation.
        """
        scene = self._current_or(context)
        img = scene.background.copy()
        rows, cols, cov = block_coverage(pos, self.cfg.block_half, self.cfg.half_size,
                                         self.cfg.image_size)
        patch = img[rows, cols].astype(np.float32)
        patch += cov[..., None] * (np.asarray(BLOCK_RGB, np.float32) - patch)
        img[rows, cols] = np.rint(patch).astype(np.uint8)
        return img

    def render_labels(self, pos: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """Raster label image (64, 64) uint8: 0 background, 1 obstacle, 2 block."""
        scene = self._current_or(context)
        lab = scene.labels.copy()
        rows, cols = block_pixel_slices(pos, self.cfg.block_half, self.cfg.half_size,
                                        self.cfg.image_size)
        lab[rows, cols] = LABEL_BLOCK
        return lab

    def pybullet_image(self) -> tuple[np.ndarray, np.ndarray]:
        """PyBullet's own top-down camera image of the current world (ER_TINY_RENDERER).

        Returns rgb (64, 64, 3) uint8 (shaded, so colours differ from the raster) and labels
        (64, 64) uint8 like ``render_labels``. Used to check the raster and to time it; about
        0.1-1 ms against a few microseconds for ``render_state``.
        """
        if not self._visuals:
            self._visuals = True
            self._build_world()
        rgb, seg = self.top_down_camera(self._client, self.cfg.half_size, self.cfg.image_size)
        labels = np.zeros(seg.shape, np.uint8)
        labels[np.isin(seg, self._obstacle_ids)] = LABEL_OBSTACLE
        labels[seg == self._body_id] = LABEL_BLOCK
        return rgb, labels


class BlockSEnv(BlockEnv):
    """BlockS: an S-shaped workspace. Two horizontal walls (0.2 thick) at y = -2/3 (attached
    to the left side, passage x in [1, 2] on the right) and y = +2/3 (attached to the right
    side, passage x in [-2, -1] on the left) split the box into three corridors.

    Difficulties: "hard" start and goal in the bottom and top corridors (both walls between
    them, order random); "medium" in adjacent corridors (one wall); "easy" a nearby goal in
    straight-line reach (sanity checks)."""

    name = "BlockS"
    difficulties = ("easy", "medium", "hard")
    WALL_Y = 2.0 / 3.0
    WALL_HALF_T = 0.1
    GAP = 1.0

    def _obstacles(self, context: np.ndarray | None) -> np.ndarray:
        H, y, t, g = self.cfg.half_size, self.WALL_Y, self.WALL_HALF_T, self.GAP
        # walls run 0.25 past the side they are attached to, into the boundary wall
        lo, hi = -H - 0.25, H - g
        return np.array([[(lo + hi) / 2, -y, (hi - lo) / 2, t, 0.0],
                         [-(lo + hi) / 2, y, (hi - lo) / 2, t, 0.0]])

    def corridors(self) -> list[tuple[float, float, float, float]]:
        """Block-centre boxes (xmin, xmax, ymin, ymax) of the bottom, middle, top corridors."""
        H, h, y, t = self.cfg.half_size, self.cfg.block_half, self.WALL_Y, self.WALL_HALF_T
        x0, x1 = -H + h, H - h
        return [(x0, x1, -H + h, -y - t - h), (x0, x1, -y + t + h, y - t - h),
                (x0, x1, y + t + h, H - h)]

    def _sample_hard(self, rng: np.random.Generator, difficulty: str,
                     scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
        c = self.corridors()
        if difficulty == "hard":
            a, b = c[0], c[2]
        else:
            a, b = (c[0], c[1]) if rng.random() < 0.5 else (c[1], c[2])
        if rng.random() < 0.5:
            a, b = b, a
        return self._uniform_box(rng, a), self._uniform_box(rng, b)


class BlockAsymEnv(BlockEnv):
    """BlockAsym: the box with a large square obstacle in the centre (half-size 0.9), so the
    free space is a ring corridor 1.1 wide, and a downward stream in the left corridor
    (block centre in x <= -0.9, |y| <= 0.6): there the upward velocity component is removed
    and a downward drift of half the max speed is added. The stream is not drawn.

    "hard": start in the left corridor below the stream, goal in the left corridor above it;
    the straight way is against the stream, so the block must go round the obstacle through
    the bottom, right and top corridors. "easy": a nearby straight-line goal whose segment
    avoids the stream."""

    name = "BlockAsym"
    difficulties = ("easy", "hard")
    CENTRE_HALF = 0.9
    one_way = OneWay(box=(-2.0, -0.9, -0.6, 0.6), direction=(0.0, -1.0))
    drift = 0.5

    def _obstacles(self, context: np.ndarray | None) -> np.ndarray:
        c = self.CENTRE_HALF
        return np.array([[0.0, 0.0, c, c, 0.0]])

    def _sample_hard(self, rng: np.random.Generator, difficulty: str,
                     scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
        H, h, c = self.cfg.half_size, self.cfg.block_half, self.CENTRE_HALF
        _, _, y0, y1 = self.one_way.box
        xs = (-H + h, -c - h)
        start = self._uniform_box(rng, (*xs, -H + h, y0 - h))
        goal = self._uniform_box(rng, (*xs, y1 + h, H - h))
        return start, goal


class BlockParamEnv(BlockEnv):
    """BlockParam: a free-standing vertical wall (0.2 thick, y in [-1.2, 1.2]) whose x
    position, the context (1 scalar, uniform in [-1, 1]), moves; passages of 0.8 above and
    below it. "hard": start and goal on opposite sides of the wall, both within its height,
    so the straight line crosses it. "easy": a nearby straight-line goal."""

    name = "BlockParam"
    difficulties = ("easy", "hard")
    context_names = ("wall_x",)
    WALL_RANGE = (-1.0, 1.0)
    WALL_HALF_T = 0.1
    WALL_HALF_LEN = 1.2

    def _initial_context(self) -> np.ndarray | None:
        return np.zeros(1, np.float32)

    def sample_context(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(*self.WALL_RANGE)], np.float32)

    def _obstacles(self, context: np.ndarray | None) -> np.ndarray:
        return np.array([[float(context[0]), 0.0, self.WALL_HALF_T, self.WALL_HALF_LEN, 0.0]])

    def _sample_hard(self, rng: np.random.Generator, difficulty: str,
                     scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
        H, h, t, L = self.cfg.half_size, self.cfg.block_half, self.WALL_HALF_T, self.WALL_HALF_LEN
        wx = float(scene.context[0])
        left = self._uniform_box(rng, (-H + h, wx - t - h, -L, L))
        right = self._uniform_box(rng, (wx + t + h, H - h, -L, L))
        return (left, right) if rng.random() < 0.5 else (right, left)


class BlockParam8Env(BlockEnv):
    """BlockParam8 (appendix D.7): the 4x4 box with 8 rectangles of random centre (uniform in
    [-1.6, 1.6]^2), half-sizes (uniform in [0.08, 0.4] each) and orientation (uniform in
    [0, pi)). Context: the 8 x (cx, cy, half_w, half_h, theta) flattened (40 floats).

    A layout is kept only if the largest connected component of the block's free space holds
    at least 90 % of it; starts and goals are drawn from that component. "hard": start and
    goal at least 3 apart (Euclidean). "easy": a nearby straight-line goal. Step limit 100
    (the appendix gives none): the geodesic of a hard case is 3-6 units, 20-40 steps."""

    name = "BlockParam8"
    difficulties = ("easy", "hard")
    N_RECTS = 8
    CENTRE_RANGE = 1.6
    HALF_RANGE = (0.08, 0.4)
    MIN_MAIN_FRACTION = 0.9
    MIN_DISTANCE = 3.0
    context_names = tuple(f"r{k}_{f}" for k in range(8)
                          for f in ("cx", "cy", "half_w", "half_h", "theta"))

    def _initial_context(self) -> np.ndarray | None:
        return self.sample_context(np.random.default_rng(0))

    def sample_context(self, rng: np.random.Generator) -> np.ndarray:
        n, c = self.N_RECTS, self.CENTRE_RANGE
        for _ in range(1000):
            rects = np.column_stack([
                rng.uniform(-c, c, n), rng.uniform(-c, c, n),
                rng.uniform(*self.HALF_RANGE, n), rng.uniform(*self.HALF_RANGE, n),
                rng.uniform(0.0, np.pi, n)]).astype(np.float32)
            grid = self._make_grid(rects.astype(np.float64))
            if grid.main_fraction < self.MIN_MAIN_FRACTION:
                continue
            pts = grid.cell_centre(np.flatnonzero(grid.main_component.ravel()))
            # a hard task needs two main-component points MIN_DISTANCE apart
            span = np.ptp(pts @ np.array([[1, 1], [1, -1]]).T / np.sqrt(2), axis=0).max()
            if max(span, np.ptp(pts, axis=0).max()) < self.MIN_DISTANCE + 0.2:
                continue
            ctx = rects.reshape(-1)
            self._scene_for(ctx, grid=grid)
            return ctx
        raise RuntimeError("could not sample a BlockParam8 layout in 1000 tries")

    def _obstacles(self, context: np.ndarray | None) -> np.ndarray:
        return np.asarray(context, dtype=np.float64).reshape(self.N_RECTS, 5)

    def _sample_hard(self, rng: np.random.Generator, difficulty: str,
                     scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
        for _ in range(200):
            a, b = self.sample_free_positions(rng, 2, scene.context).astype(np.float64)
            if np.linalg.norm(a - b) >= self.MIN_DISTANCE:
                return a, b
        return None
