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
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pybullet as p

from envs.base import ImageEnvMixin
from envs.geometry import (
    ConfigGrid,
    OneWay,
    block_coverage,
    block_pixel_slices,
    is_free,
    rasterise_obstacles,
    segment_is_free,
)

logger = logging.getLogger(__name__)

BACKGROUND_RGB = (236, 236, 236)
OBSTACLE_RGB = (45, 55, 100)
BLOCK_RGB = (220, 40, 40)
LABEL_BACKGROUND, LABEL_OBSTACLE, LABEL_BLOCK = 0, 1, 2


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


@dataclass(frozen=True, eq=False)
class Task:
    """One test case: where the block starts, where it should go, and the scene."""

    start: np.ndarray
    """(2,) float32 block start position."""
    goal: np.ndarray
    """(2,) float32 goal position."""
    goal_image: np.ndarray
    """(64, 64, 3) uint8: the scene with the block at the goal."""
    context: np.ndarray | None
    """(P,) float32 context parameters, None for unparameterised envs."""
    context_image: np.ndarray | None
    """(64, 64, 3) uint8 scene without the block, None for unparameterised envs."""
    difficulty: str


@dataclass(eq=False)
class Scene:
    """One obstacle layout with its cached rendering and configuration-space grid."""

    context: np.ndarray | None
    obstacles: np.ndarray  # (K, 5)
    background: np.ndarray  # (S, S, 3) uint8
    labels: np.ndarray  # (S, S) uint8
    grid: ConfigGrid | None = None


def _key(context: np.ndarray | None) -> bytes | None:
    return None if context is None else np.asarray(context, dtype=np.float32).tobytes()


class BlockEnv(ImageEnvMixin, gym.Env[np.ndarray, np.ndarray]):
    """Base class of the block environments; subclasses define the scene and the test cases.

    ``reset(seed=..., options=...)`` options: ``{"task": Task}`` starts that task;
    ``{"start": (2,), "goal": (2,) optional, "context": (P,) optional}`` places the block
    (a missing goal is drawn from the free space, a missing context keeps the current one);
    no options: a task of ``default_difficulty`` drawn from ``np_random``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}
    name: ClassVar[str] = ""
    default_max_steps: ClassVar[int] = 100
    difficulties: ClassVar[tuple[str, ...]] = ("easy", "hard")
    default_difficulty: ClassVar[str] = "hard"
    context_names: ClassVar[tuple[str, ...]] = ()
    one_way: ClassVar[OneWay | None] = None
    drift: ClassVar[float] = 0.0  # flow speed inside ``one_way``, as a fraction of max_speed
    cfg_class: ClassVar[type] = BlockCfg
    position_names: ClassVar[tuple[str, str]] = ("x", "y")
    """Names of the two controlled coordinates, the first two entries of ``info["state"]``."""
    position_noun: ClassVar[str] = "block position"
    easy_distance: ClassVar[tuple[float, float]] = (0.3, 1.0)
    """Range of start-goal distances of "easy" test cases (state units)."""
    _scene_cache_size: ClassVar[int] = 16

    def __init__(self, render_mode: str | None = None, cfg: BlockCfg | None = None,
                 **overrides: Any):
        self._configure(cfg or self.cfg_class(), overrides, render_mode, action_dim=2)
        cfg = self.cfg
        self.state_names: tuple[str, ...] = self.position_names + self.context_names
        self._scenes: OrderedDict[bytes | None, Scene] = OrderedDict()
        self._client = p.connect(p.DIRECT)
        self._visuals = False  # PyBullet visual shapes, only needed by pybullet_image()
        self._block_id = -1
        self._obstacle_ids: list[int] = []
        self._scene = self._scene_for(self._initial_context())
        self._pos = np.zeros(2)
        self._goal = np.zeros(2)
        self._elapsed = 0
        self._obs: np.ndarray | None = None
        self._build_world()

    # -- subclass hooks -----------------------------------------------------------------
    def _obstacles(self, context: np.ndarray | None) -> np.ndarray:
        """The (K, 5) obstacle rectangles of a context (walls inside the workspace)."""
        raise NotImplementedError

    def _initial_context(self) -> np.ndarray | None:
        return None

    def sample_context(self, rng: np.random.Generator) -> np.ndarray | None:
        """A random context (P,) float32 from the env's fixed range; None if unparameterised."""
        return None

    def _sample_hard(self, rng: np.random.Generator, difficulty: str,
                     scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
        """A (start, goal) candidate of a non-easy difficulty, checked by the caller (None:
        no candidate this try)."""
        raise NotImplementedError

    # -- scenes ---------------------------------------------------------------------------
    @property
    def is_parameterised(self) -> bool:
        return bool(self.context_names)

    def _check_context(self, context: np.ndarray | None) -> np.ndarray | None:
        if not self.is_parameterised:
            if context is not None:
                raise ValueError(f"{self.name} has no context parameters; pass context=None")
            return None
        if context is None:
            raise ValueError(f"{self.name} needs a context ({len(self.context_names)} floats)")
        c = np.asarray(context, dtype=np.float32).reshape(-1)
        if c.shape != (len(self.context_names),):
            raise ValueError(f"{self.name} context must have shape ({len(self.context_names)},),"
                             f" got {np.shape(context)}")
        return c

    def _scene_for(self, context: np.ndarray | None, grid: ConfigGrid | None = None) -> Scene:
        context = self._check_context(context)
        k = _key(context)
        scene = self._scenes.get(k)
        if scene is None:
            obstacles = self._obstacles(context)
            background, labels = self._render_background(obstacles)
            scene = Scene(context, obstacles, background, labels, grid)
            self._scenes[k] = scene
            if len(self._scenes) > self._scene_cache_size:
                self._scenes.popitem(last=False)
        else:
            self._scenes.move_to_end(k)
        return scene

    def _render_background(self, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The scene without the block: rgb (S, S, 3) uint8 and labels (S, S) uint8."""
        S = self.cfg.image_size
        labels = rasterise_obstacles(obstacles, self.cfg.half_size, S).astype(np.uint8)
        background = np.empty((S, S, 3), np.uint8)
        background[:] = BACKGROUND_RGB
        background[labels == LABEL_OBSTACLE] = OBSTACLE_RGB
        return background, labels

    def _free(self, points: np.ndarray, scene: Scene) -> np.ndarray:
        """Whether each position (N, 2) is free in the scene: (N,) bool."""
        return is_free(points, scene.obstacles, self.cfg.half_size, self.cfg.block_half)

    def _segment_free(self, a: np.ndarray, b: np.ndarray, scene: Scene) -> bool:
        """Whether the straight line from position a (2,) to b (2,) stays free."""
        return segment_is_free(a, b, scene.obstacles, self.cfg.half_size, self.cfg.block_half)

    def _position_box(self) -> tuple[Any, Any]:
        """Bounds (low, high), scalars or (2,), of the positions ``sample_free_positions``
        draws from before the free-space test."""
        H, h = self.cfg.half_size, self.cfg.block_half
        return -H + h, H - h

    def _reached(self, pos: np.ndarray, goal: np.ndarray) -> bool:
        """Success test: within ``goal_tol`` of the goal (Euclidean)."""
        return bool(np.linalg.norm(pos - goal) <= self.cfg.goal_tol)

    def _current_or(self, context: np.ndarray | None) -> Scene:
        return self._scene if context is None else self._scene_for(context)

    def _grid(self, scene: Scene) -> ConfigGrid:
        if scene.grid is None:
            scene.grid = self._make_grid(scene.obstacles)
        return scene.grid

    def _make_grid(self, obstacles: np.ndarray) -> ConfigGrid:
        return ConfigGrid(obstacles, self.cfg.half_size, self.cfg.block_half,
                          self.cfg.grid_cells, one_way=self.one_way)

    @property
    def context(self) -> np.ndarray | None:
        """Current context parameters (P,) float32, or None."""
        return None if self._scene.context is None else self._scene.context.copy()

    # -- physics ------------------------------------------------------------------------
    def _box(self, obstacle: np.ndarray | tuple, height: float = 0.5) -> int:
        cx, cy, hw, hh, th = (float(v) for v in obstacle)
        cid = self._client
        half = [hw, hh, height / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = (p.createVisualShape(p.GEOM_BOX, halfExtents=half,
                                   rgbaColor=[c / 255 for c in OBSTACLE_RGB] + [1],
                                   physicsClientId=cid) if self._visuals else -1)
        body = p.createMultiBody(0, col, vis, [cx, cy, 0.0],
                                 p.getQuaternionFromEuler([0, 0, th]), physicsClientId=cid)
        p.changeDynamics(body, -1, lateralFriction=0.0, restitution=0.0, physicsClientId=cid)
        return body

    def _build_world(self) -> None:
        """(Re)create the whole PyBullet world for the current scene, block at ``_pos``."""
        cid, H = self._client, self.cfg.half_size
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, 0, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=self.cfg.control_dt / self.cfg.substeps,
                                    numSubSteps=1, physicsClientId=cid)
        T = 0.5  # boundary walls lie outside the workspace (and the image)
        for wall in ((0, H + T, H + 2 * T, T, 0), (0, -H - T, H + 2 * T, T, 0),
                     (H + T, 0, T, H + 2 * T, 0), (-H - T, 0, T, H + 2 * T, 0)):
            self._box(wall)
        self._obstacle_ids = [self._box(o) for o in self._scene.obstacles]
        col, vis = self._block_shapes()
        # fixed base + prismatic x + prismatic y: orientation and z are fixed by construction
        self._block_id = p.createMultiBody(
            baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
            basePosition=[0, 0, 0], linkMasses=[0.1, 1.0], linkCollisionShapeIndices=[-1, col],
            linkVisualShapeIndices=[-1, vis], linkPositions=[[0, 0, 0], [0, 0, 0]],
            linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 1],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2, linkJointAxis=[[1, 0, 0], [0, 1, 0]],
            physicsClientId=cid)
        for link in (0, 1):
            p.changeDynamics(self._block_id, link, lateralFriction=0.0, restitution=0.0,
                             linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                             physicsClientId=cid)
        for j in (0, 1):
            p.resetJointState(self._block_id, j, float(self._pos[j]), 0.0, physicsClientId=cid)
        p.setJointMotorControlArray(self._block_id, [0, 1], p.VELOCITY_CONTROL,
                                    targetVelocities=[0.0, 0.0],
                                    forces=[self.cfg.motor_force] * 2, physicsClientId=cid)

    def _block_shapes(self) -> tuple[int, int]:
        """Collision and visual shape ids (visual -1 without visuals) of the moving body."""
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

    def _simulate(self, action: np.ndarray) -> None:
        cid = self._client
        v = self._velocity(self._pos, action.astype(np.float64) * self.cfg.max_speed)
        p.setJointMotorControlArray(self._block_id, [0, 1], p.VELOCITY_CONTROL,
                                    targetVelocities=[float(v[0]), float(v[1])],
                                    forces=[self.cfg.motor_force] * 2, physicsClientId=cid)
        for _ in range(self.cfg.substeps):
            p.stepSimulation(physicsClientId=cid)
        js = p.getJointStates(self._block_id, [0, 1], physicsClientId=cid)
        self._pos = np.array([js[0][0], js[1][0]])

    # -- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "task" in options:
            task: Task = options["task"]
            scene = self._scene_for(task.context)
            start, goal = task.start, task.goal
        elif "start" in options:
            scene = (self._scene_for(options["context"]) if options.get("context") is not None
                     else self._scene)
            start = options["start"]
            goal = options.get("goal")
            if goal is None:
                goal = self.sample_free_positions(self.np_random, 1, scene.context)[0]
        else:
            task = self.sample_task(self.np_random)
            scene = self._scene_for(task.context)
            start, goal = task.start, task.goal
        start = np.asarray(start, dtype=np.float64).reshape(2)
        if not self._free(start[None], scene)[0]:
            raise ValueError(f"start {start} is not a free {self.position_noun} in {self.name}")
        self._scene = scene
        self._pos = start
        self._goal = np.asarray(goal, dtype=np.float64).reshape(2)
        self._elapsed = 0
        self._build_world()
        self._obs = self.render_state(self._pos)
        return self._obs.copy(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = self._check_action(action, 2)
        self._simulate(np.clip(a, -1.0, 1.0))
        self._elapsed += 1
        dist = float(np.linalg.norm(self._pos - self._goal))
        terminated = self._reached(self._pos, self._goal)
        truncated = (not terminated) and self._elapsed >= self.max_steps
        self._obs = self.render_state(self._pos)
        return self._obs.copy(), -dist, terminated, truncated, self._info()

    def close(self) -> None:
        if getattr(self, "_client", -1) >= 0:
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:  # already gone
                pass
            self._client = -1

    def _info(self) -> dict[str, Any]:
        return {"state": self.state(), "success": self._reached(self._pos, self._goal),
            "goal": self._goal.astype(np.float32)}

    # -- state and images ----------------------------------------------------------------
    def state(self) -> np.ndarray:
        """True low-dimensional state: (2 + P,) float32, block x, y then the context."""
        parts = [self._pos]
        if self._scene.context is not None:
            parts.append(self._scene.context)
        return np.concatenate(parts).astype(np.float32)

    @property
    def block_position(self) -> np.ndarray:
        """(2,) float64 true block position."""
        return self._pos.copy()

    @property
    def goal(self) -> np.ndarray:
        """(2,) float64 current goal."""
        return self._goal.copy()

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

    def context_image(self, context: np.ndarray | None = None) -> np.ndarray:
        """The scene without the block (64, 64, 3) uint8 (None: the current context)."""
        return self._current_or(context).background.copy()

    def pybullet_image(self) -> tuple[np.ndarray, np.ndarray]:
        """PyBullet's own top-down camera image of the current world (ER_TINY_RENDERER).

        Returns rgb (64, 64, 3) uint8 (shaded, so colours differ from the raster) and labels
        (64, 64) uint8 like ``render_labels``. Used to check the raster and to time it; about
        0.1-1 ms against a few microseconds for ``render_state``.
        """
        if not self._visuals:
            self._visuals = True
            self._build_world()
        S, H = self.cfg.image_size, self.cfg.half_size
        s = 2 * H / S
        dist = 1000.0  # far, narrow perspective camera = orthographic to 1e-3 px
        # TinyRenderer samples pixel corners; shift half a pixel to sample the centres
        eye, target = [s / 2, s / 2, dist], [s / 2, s / 2, 0.0]
        view = p.computeViewMatrix(eye, target, [0, 1, 0], physicsClientId=self._client)
        fov = float(np.degrees(2 * np.arctan(H / dist)))
        proj = p.computeProjectionMatrixFOV(fov, 1.0, dist - 10, dist + 10,
                                            physicsClientId=self._client)
        _, _, rgb, _, seg = p.getCameraImage(S, S, view, proj, renderer=p.ER_TINY_RENDERER,
                                             physicsClientId=self._client)
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(S, S, 4)[..., :3].copy()
        seg = np.asarray(seg).reshape(S, S)
        labels = np.zeros((S, S), np.uint8)
        labels[np.isin(seg, self._obstacle_ids)] = LABEL_OBSTACLE
        labels[seg == self._block_id] = LABEL_BLOCK
        return rgb, labels

    # -- free space, geodesics ------------------------------------------------------------
    def config_grid(self, context: np.ndarray | None = None) -> ConfigGrid:
        """The configuration-space grid of a context (None: current), built once and cached."""
        return self._grid(self._current_or(context))

    def free_space_mask(self, context: np.ndarray | None = None,
                        cells: int | None = None) -> np.ndarray:
        """Cells where the block fits: (cells, cells) bool, ``mask[i, j]`` = x index i,
        y index j. ``cells`` None: the full ``grid_cells`` grid; otherwise a coarser grid
        (dividing ``grid_cells``) whose cell is free if any part of it is."""
        grid = self.config_grid(context)
        return grid.mask.copy() if cells is None else grid.coarse_mask(cells)

    def geodesic_distance(self, p: np.ndarray, q: np.ndarray,
                          context: np.ndarray | None = None) -> float:
        """Shortest free-space path length for the block from p (2,) to q (2,) (inf if q is
        unreachable). Directed where the env has a one-way stream (BlockAsym)."""
        return float(self.geodesic_distances(np.reshape(p, (1, 2)), np.reshape(q, (1, 2)),
                                             context)[0])

    def geodesic_distances(self, P: np.ndarray, Q: np.ndarray,
                           context: np.ndarray | None = None) -> np.ndarray:
        """Vectorised ``geodesic_distance``: P, Q (N, 2) -> (N,) float64, one Dijkstra per
        unique goal cell of Q (cached)."""
        return self.config_grid(context).distances(P, Q)

    # -- sampling ----------------------------------------------------------------------------
    def sample_free_positions(self, rng: np.random.Generator, n: int,
                              context: np.ndarray | None = None) -> np.ndarray:
        """n block positions uniform over the free space's main connected component: (n, 2)
        float32."""
        scene = self._current_or(context)
        grid = self._grid(scene)
        lo, hi = self._position_box()
        out = np.empty((0, 2), np.float32)
        while out.shape[0] < n:
            cand = rng.uniform(lo, hi, size=(max(2 * (n - out.shape[0]), 8), 2))
            cand = cand.astype(np.float32)
            ok = self._free(cand, scene)
            flat = grid.cell_of(cand)
            ok &= grid.main_component.ravel()[flat]
            out = np.concatenate([out, cand[ok]])
        return out[:n]

    def sample_task(self, rng: np.random.Generator, difficulty: str | None = None,
                    context: np.ndarray | None = None) -> Task:
        """A random test case. ``difficulty``: one of ``difficulties`` (None: the default);
        ``context``: for parameterised envs, None draws one with ``sample_context``."""
        difficulty = difficulty or self.default_difficulty
        if difficulty not in self.difficulties:
            raise ValueError(f"{self.name} difficulty must be one of {self.difficulties}, "
                             f"got {difficulty!r}")
        if self.is_parameterised and context is None:
            context = self.sample_context(rng)
        scene = self._scene_for(context)
        # test cases belong to the env, not to a max_steps override: budget at Table 6's limit
        budget = self.cfg.solvable_fraction * self.default_max_steps * self.cfg.max_step
        for _ in range(1000):
            if difficulty == "easy":
                start, goal = self._sample_easy(rng, scene)
            else:
                pair = self._sample_hard(rng, difficulty, scene)
                if pair is None:
                    continue
                start, goal = pair
            start = np.asarray(start, np.float32)
            goal = np.asarray(goal, np.float32)
            pts = np.stack([start, goal])
            if not self._free(pts, scene).all():
                continue
            if difficulty != "easy" and self._grid(scene).distances(
                    start[None], goal[None])[0] > budget:
                continue
            break
        else:
            raise RuntimeError(f"could not sample a {difficulty} task for {self.name} in 1000 "
                               f"tries (context {scene.context})")
        return Task(start=start, goal=goal, goal_image=self.render_state(goal, scene.context),
                    context=None if scene.context is None else scene.context.copy(),
                    context_image=(None if scene.context is None
                                   else scene.background.copy()),
                    difficulty=difficulty)

    def _sample_easy(self, rng: np.random.Generator,
                     scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """A nearby goal (``easy_distance`` away, 0.3-1.0 for the blocks) reachable in a
        straight line (not through a stream)."""
        while True:
            start = self.sample_free_positions(rng, 1, scene.context)[0].astype(np.float64)
            r, th = rng.uniform(*self.easy_distance), rng.uniform(0, 2 * np.pi)
            goal = start + r * np.array([np.cos(th), np.sin(th)])
            if not self._free(goal[None], scene)[0]:
                continue
            if not self._segment_free(start, goal, scene):
                continue
            if self.one_way is not None:
                t = np.linspace(0, 1, 50)[:, None]
                if self.one_way.contains(start + t * (goal - start)).any():
                    continue
            return start, goal

    @staticmethod
    def _uniform_box(rng: np.random.Generator, box: tuple[float, float, float, float]
                     ) -> np.ndarray:
        x0, x1, y0, y1 = box
        return np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])


class BlockSEnv(BlockEnv):
    """BlockS: an S-shaped workspace. Two horizontal walls (0.2 thick) at y = -2/3 (attached
    to the left side, passage x in [1, 2] on the right) and y = +2/3 (attached to the right
    side, passage x in [-2, -1] on the left) split the box into three corridors.

    Difficulties: "hard" start and goal in the bottom and top corridors (both walls between
    them, order random); "medium" in adjacent corridors (one wall); "easy" a nearby goal in
    straight-line reach (sanity checks)."""

    name = "BlockS"
    default_max_steps = 100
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
    default_max_steps = 100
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
    default_max_steps = 50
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
    default_max_steps = 100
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
