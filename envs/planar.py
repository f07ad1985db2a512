"""The planar-scene environments' common ground: a top-down 2-D scene of static obstacles
(the context places them), simulated in PyBullet (DIRECT mode) and observed as rasterised
RGB images, whose state is a pair of controlled coordinates (a block's position, an arm's
joint angles, an end-effector's position) plus the context.

``PlanarSceneEnv`` holds what the block environments (``envs.block``) and the arms
(``envs.arm``, ``envs.reach``) share: the scene cache and its configuration-space grid
(free space, geodesics), the PyBullet client and the velocity-controlled two-joint body, the
gymnasium API, and test-case sampling. ``SlidingBodyEnv`` adds the world of a body that slides
on two prismatic joints (x, y) among box obstacles inside boundary walls: the block, Reach's
fingers. docs/ENVIRONMENTS.md gives the design and the measurements.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pybullet as p

from envs.base import ImageEnvMixin, Task
from envs.geometry import ConfigGrid, OneWay, rasterise_obstacles

BACKGROUND_RGB = (236, 236, 236)
OBSTACLE_RGB = (45, 55, 100)
CONTROLLED_RGB = (220, 40, 40)
"""The colour of what the action moves: the block, the arm's first link, the Panda's hand."""
LABEL_BACKGROUND, LABEL_OBSTACLE = 0, 1


@dataclass(eq=False)
class Scene:
    """One obstacle layout with its cached rendering and configuration-space grid."""

    context: np.ndarray | None
    obstacles: np.ndarray  # (K, 5) boxes, or an env's own rows (PlanarArm: (K, 3) discs)
    background: np.ndarray  # (S, S, 3) uint8
    labels: np.ndarray  # (S, S) uint8
    grid: ConfigGrid | None = None


def _key(context: np.ndarray | None) -> bytes | None:
    return None if context is None else np.asarray(context, dtype=np.float32).tobytes()


class PlanarSceneEnv(ImageEnvMixin, gym.Env[np.ndarray, np.ndarray]):
    """Base class of the planar-scene environments; subclasses define the scene, its
    collision tests, the body's world and its drawing, and the hard test cases.

    A position is the pair of controlled coordinates (``position_names``), the first two
    entries of ``info["state"]``; the context follows them. ``reset(seed=...,
    options=...)`` options: ``{"task": Task}`` starts that task; ``{"start": (2,), "goal":
    (2,) optional, "context": (P,) optional}`` places the body (a missing goal is drawn from
    the free space, a missing context keeps the current one); no options: a task of
    ``default_difficulty`` drawn from ``np_random``. Every ``reset`` rebuilds the PyBullet
    world, so an episode depends only on its task and its actions.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}
    name: ClassVar[str] = ""
    difficulties: ClassVar[tuple[str, ...]] = ("easy", "hard")
    default_difficulty: ClassVar[str] = "hard"
    context_names: ClassVar[tuple[str, ...]] = ()
    one_way: ClassVar[OneWay | None] = None
    """A region of the scene that the body may cross in one direction only (None: none)."""
    cfg_class: ClassVar[type]
    """The config dataclass: ``half_size`` (the position box's half side), ``image_size``,
    ``grid_cells``, ``goal_tol``, ``max_step``, ``solvable_fraction``, ``control_dt``,
    ``substeps``, ``motor_force``, ``max_speed``, ``max_steps``."""
    position_names: ClassVar[tuple[str, str]] = ("x", "y")
    """Names of the two controlled coordinates, the first two entries of ``info["state"]``."""
    position_noun: ClassVar[str] = "position"
    easy_distance: ClassVar[tuple[float, float]] = (0.3, 1.0)
    """Range of start-goal distances of "easy" test cases (state units)."""
    _scene_cache_size: ClassVar[int] = 16

    def __init__(self, render_mode: str | None = None, cfg: Any = None, **overrides: Any):
        self._configure(cfg or self.cfg_class(), overrides, render_mode, action_dim=2)
        self.state_names: tuple[str, ...] = self.position_names + self.context_names
        self._scenes: OrderedDict[bytes | None, Scene] = OrderedDict()
        self._client = p.connect(p.DIRECT)
        self._visuals = False  # PyBullet visual shapes, only needed by pybullet_image()
        self._body_id = -1  # the controlled multibody: its joints 0 and 1 are the position
        self._obstacle_ids: list[int] = []
        self._scene = self._scene_for(self._initial_context())
        self._pos = np.zeros(2)
        self._goal = np.zeros(2)
        self._elapsed = 0
        self._obs: np.ndarray | None = None
        self._build_world()

    # -- subclass hooks -----------------------------------------------------------------
    def _obstacles(self, context: np.ndarray | None) -> np.ndarray:
        """The obstacle rows of a context (boxes (K, 5) unless the env says otherwise)."""
        raise NotImplementedError

    def _obstacle_labels(self, obstacles: np.ndarray) -> np.ndarray:
        """The (S, S) raster of the obstacles: ``LABEL_OBSTACLE`` where one covers a pixel
        centre, else ``LABEL_BACKGROUND``."""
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

    def _free(self, points: np.ndarray, scene: Scene) -> np.ndarray:
        """Whether each position (N, 2) is free in the scene: (N,) bool."""
        raise NotImplementedError

    def _segment_free(self, a: np.ndarray, b: np.ndarray, scene: Scene) -> bool:
        """Whether the straight line from position a (2,) to b (2,) stays free."""
        raise NotImplementedError

    def _position_box(self) -> tuple[Any, Any]:
        """Bounds (low, high), scalars or (2,), of the positions ``sample_free_positions``
        draws from before the free-space test."""
        raise NotImplementedError

    def _make_grid(self, obstacles: np.ndarray) -> ConfigGrid:
        """The configuration-space grid of an obstacle layout."""
        raise NotImplementedError

    def _build_world(self) -> None:
        """(Re)create the whole PyBullet world for the current scene, the body at ``_pos``,
        its joints 0 and 1 under velocity control (``_simulate``)."""
        raise NotImplementedError

    def render_state(self, pos: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """The observation with the body at ``pos`` (2,) in ``context`` (None: current):
        (64, 64, 3) uint8. Pure: does not touch the simulation."""
        raise NotImplementedError

    def render_labels(self, pos: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """Raster label image (64, 64) uint8 at the pixel centres."""
        raise NotImplementedError

    def pybullet_image(self) -> tuple[np.ndarray, np.ndarray]:
        """PyBullet's own top-down camera image of the current world: rgb (64, 64, 3) uint8
        and labels (64, 64) uint8 like ``render_labels``."""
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
        """The scene without the body: rgb (S, S, 3) uint8 and labels (S, S) uint8."""
        S = self.cfg.image_size
        labels = self._obstacle_labels(obstacles).astype(np.uint8)
        background = np.empty((S, S, 3), np.uint8)
        background[:] = BACKGROUND_RGB
        background[labels == LABEL_OBSTACLE] = OBSTACLE_RGB
        return background, labels

    def _reached(self, pos: np.ndarray, goal: np.ndarray) -> bool:
        """Success test: within ``goal_tol`` of the goal (Euclidean)."""
        return bool(np.linalg.norm(pos - goal) <= self.cfg.goal_tol)

    def _current_or(self, context: np.ndarray | None) -> Scene:
        return self._scene if context is None else self._scene_for(context)

    def _grid(self, scene: Scene) -> ConfigGrid:
        if scene.grid is None:
            scene.grid = self._make_grid(scene.obstacles)
        return scene.grid

    @property
    def context(self) -> np.ndarray | None:
        """Current context parameters (P,) float32, or None."""
        return None if self._scene.context is None else self._scene.context.copy()

    # -- physics ------------------------------------------------------------------------
    def _velocity(self, pos: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The joint velocities commanded for a step that asks for ``v`` at ``pos`` (the
        scene's flow, joint limits); as asked unless the env says otherwise."""
        return v

    def _simulate(self, action: np.ndarray) -> None:
        """One env step: the two joints' motors at ``_velocity`` of ``action * max_speed``
        for ``substeps`` PyBullet steps, then read the position back."""
        cid = self._client
        v = self._velocity(self._pos, action.astype(np.float64) * self.cfg.max_speed)
        p.setJointMotorControlArray(self._body_id, [0, 1], p.VELOCITY_CONTROL,
                                    targetVelocities=[float(v[0]), float(v[1])],
                                    forces=[self.cfg.motor_force] * 2, physicsClientId=cid)
        for _ in range(self.cfg.substeps):
            p.stepSimulation(physicsClientId=cid)
        js = p.getJointStates(self._body_id, [0, 1], physicsClientId=cid)
        self._pos = np.array([js[0][0], js[1][0]])

    def _set_physics(self) -> None:
        """Empty the world: no gravity, ``substeps`` PyBullet steps per env step."""
        cid, cfg = self._client, self.cfg
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, 0, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=cfg.control_dt / cfg.substeps,
                                    numSubSteps=1, physicsClientId=cid)

    @staticmethod
    def top_down_camera(cid: int, half: float, size: int, flags: int | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
        """PyBullet's TinyRenderer image of the square ``[-half, half]^2`` seen from above
        (a far, narrow perspective camera: orthographic to 1e-3 px; shifted half a pixel, as
        TinyRenderer samples pixel corners, so it samples the centres like the raster): rgb
        (size, size, 3) uint8 and the segmentation buffer (size, size) int (``flags``:
        PyBullet's segmentation flags, None for its default)."""
        s = 2 * half / size
        dist = 1000.0
        eye, target = [s / 2, s / 2, dist], [s / 2, s / 2, 0.0]
        view = p.computeViewMatrix(eye, target, [0, 1, 0], physicsClientId=cid)
        fov = float(np.degrees(2 * np.arctan(half / dist)))
        proj = p.computeProjectionMatrixFOV(fov, 1.0, dist - 10, dist + 10, physicsClientId=cid)
        extra = {} if flags is None else {"flags": flags}
        _, _, rgb, _, seg = p.getCameraImage(size, size, view, proj,
                                             renderer=p.ER_TINY_RENDERER,
                                             physicsClientId=cid, **extra)
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(size, size, 4)[..., :3].copy()
        return rgb, np.asarray(seg).reshape(size, size)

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
        """True low-dimensional state: (2 + P,) float32, the position then the context."""
        parts = [self._pos]
        if self._scene.context is not None:
            parts.append(self._scene.context)
        return np.concatenate(parts).astype(np.float32)

    @property
    def position(self) -> np.ndarray:
        """(2,) float64 true position (the two controlled coordinates)."""
        return self._pos.copy()

    @property
    def block_position(self) -> np.ndarray:
        """The older name of ``position`` (every planar scene had it: a block's position,
        an arm's joint angles, an end-effector's position)."""
        return self.position

    @property
    def goal(self) -> np.ndarray:
        """(2,) float64 current goal."""
        return self._goal.copy()

    def context_image(self, context: np.ndarray | None = None) -> np.ndarray:
        """The scene without the body (64, 64, 3) uint8 (None: the current context)."""
        return self._current_or(context).background.copy()

    # -- free space, geodesics ------------------------------------------------------------
    def config_grid(self, context: np.ndarray | None = None) -> ConfigGrid:
        """The configuration-space grid of a context (None: current), built once and cached."""
        return self._grid(self._current_or(context))

    def free_space_mask(self, context: np.ndarray | None = None,
                        cells: int | None = None) -> np.ndarray:
        """Cells where the body fits: (cells, cells) bool, ``mask[i, j]`` = first coordinate
        index i, second index j. ``cells`` None: the full ``grid_cells`` grid; otherwise a
        coarser grid (dividing ``grid_cells``) whose cell is free if any part of it is."""
        grid = self.config_grid(context)
        return grid.mask.copy() if cells is None else grid.coarse_mask(cells)

    def geodesic_distance(self, p: np.ndarray, q: np.ndarray,
                          context: np.ndarray | None = None) -> float:
        """Shortest free-space path length from position p (2,) to q (2,) (inf if q is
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
        """n positions uniform over the free space's main connected component: (n, 2)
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
        ``context``: for parameterised envs, None draws one with ``sample_context``. A case
        other than "easy" is kept only if its geodesic is at most ``solvable_fraction`` of
        what the Table 6 limit allows (``default_max_steps * max_step``)."""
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
        """A nearby goal (``easy_distance`` away) reachable in a straight line (not through
        a one-way stream)."""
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


class SlidingBodyEnv(PlanarSceneEnv):
    """A planar scene of box obstacles (K, 5) = (cx, cy, half_w, half_h, theta) inside
    boundary walls, and a body that slides through it on two prismatic joints (x, y) of a
    fixed base, so its orientation and height never change; frictionless contacts, no
    gravity. Subclasses give the body's shapes (``_body_shapes``): the block, Reach's
    fingers."""

    def _body_shapes(self) -> tuple[int, int]:
        """Collision and visual shape ids (visual -1 without visuals) of the moving body."""
        raise NotImplementedError

    def _obstacle_labels(self, obstacles: np.ndarray) -> np.ndarray:
        return rasterise_obstacles(obstacles, self.cfg.half_size, self.cfg.image_size)

    def _box(self, obstacle: np.ndarray | tuple, height: float = 0.5) -> int:
        """A static, frictionless box body (cx, cy, half_w, half_h, theta) standing on z = 0."""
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
        """(Re)create the whole PyBullet world for the current scene, the body at ``_pos``."""
        self._set_physics()
        cid, H = self._client, self.cfg.half_size
        T = 0.5  # boundary walls lie outside the workspace (and the image)
        for wall in ((0, H + T, H + 2 * T, T, 0), (0, -H - T, H + 2 * T, T, 0),
                     (H + T, 0, T, H + 2 * T, 0), (-H - T, 0, T, H + 2 * T, 0)):
            self._box(wall)
        self._obstacle_ids = [self._box(o) for o in self._scene.obstacles]
        col, vis = self._body_shapes()
        # fixed base + prismatic x + prismatic y: orientation and z are fixed by construction
        self._body_id = p.createMultiBody(
            baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
            basePosition=[0, 0, 0], linkMasses=[0.1, 1.0], linkCollisionShapeIndices=[-1, col],
            linkVisualShapeIndices=[-1, vis], linkPositions=[[0, 0, 0], [0, 0, 0]],
            linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 1],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2, linkJointAxis=[[1, 0, 0], [0, 1, 0]],
            physicsClientId=cid)
        for link in (0, 1):
            p.changeDynamics(self._body_id, link, lateralFriction=0.0, restitution=0.0,
                             linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                             physicsClientId=cid)
        for j in (0, 1):
            p.resetJointState(self._body_id, j, float(self._pos[j]), 0.0, physicsClientId=cid)
        p.setJointMotorControlArray(self._body_id, [0, 1], p.VELOCITY_CONTROL,
                                    targetVelocities=[0.0, 0.0],
                                    forces=[self.cfg.motor_force] * 2, physicsClientId=cid)
