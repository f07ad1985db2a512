"""Reach (appendix B; Table 6's PandaReach): the end-effector of a Franka Panda arm is moved in
a horizontal plane above a table, round a T-shaped obstacle in the middle of the workspace,
to a goal position. Observed top-down as 64x64 RGB images (docs/ENVIRONMENTS.md).

- Workspace: the square ``[-0.25, 0.25]^2`` m of table top (world frame, the table top at
  z = 0); the image shows exactly it, 128 px per metre (7.8 mm a pixel). The Panda
  (``franka_panda/panda.urdf`` of pybullet_data) stands on the table at (-0.5, 0), outside
  the image on the left; its arm reaches in from there.
- The end-effector (the point between the finger tips, ``panda_grasptarget``) moves at
  z = 0.10 m with the hand pointing down. Only the fingers reach below the top of the T
  (z = 0.12 m), so only they can touch it: in the simulation the fingers are a vertical
  cylinder of radius ``ee_radius`` = 0.035 m on two prismatic joints (x, y), velocity
  controlled and stopped by the T and the workspace walls exactly like the block of the
  block environments; the rest of the arm passes above the T (tested).
- The arm's posture is inverse kinematics of the end-effector position (PyBullet's IK on the
  Panda, always solved from one fixed rest posture), so the image is a function of the state
  and a state is two numbers. The picture draws the Panda
  as capsules between its link frames, grey shaded by height, and the hand (link 7 and the
  hand across its fingers, 0.2 m) red and on top; PyBullet's own camera on the Panda's
  meshes agrees with it (tested), at about a twentieth of the cost.
- Action ``a`` in ``[-1, 1]^2``: end-effector velocity ``a * max_speed`` (0.2 m/s) per axis
  for a control step of 0.1 s: at most 2 cm (2.6 px) per axis per step.
- State ``info["state"]``: (x, y) of the end-effector, float32. Success: within
  ``goal_tol`` = 2 cm of the goal; reward ``-||pos - goal||``.
- The T: a crossbar 0.04 m thick along y (x in [0.07, 0.11], |y| <= 0.15) and a stem 0.04 m
  thick along x from it towards the robot (x in [-0.13, 0.07], |y| <= 0.02), leaving two
  pockets between the stem and the crossbar's arms, open towards the robot. Hard test cases
  (the default): start in one pocket, goal in the other, so the straight line crosses the
  stem and the end-effector must leave the pocket, round the stem's end and enter the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pybullet as p
import pybullet_data

from envs.geometry import (
    ConfigGrid,
    capsule_coverage,
    capsule_distances,
    rect_signed_distance,
)
from envs.planar import (
    BACKGROUND_RGB,
    CONTROLLED_RGB,
    LABEL_OBSTACLE,
    OBSTACLE_RGB,
    Scene,
    SlidingBodyEnv,
)

ARM_LOW_RGB = np.array([95.0, 100.0, 110.0])
ARM_HIGH_RGB = np.array([205.0, 208.0, 215.0])
HAND_RGB = CONTROLLED_RGB
LABEL_ARM, LABEL_HAND = 2, 3
PANDA_URDF = "franka_panda/panda.urdf"
PANDA_EE_LINK = 11  # panda_grasptarget: between the finger tips
PANDA_HAND_LINK = 8
PANDA_REST = (0.0, 0.0, 0.0, -2.0, 0.0, 2.0, 0.785)
"""Posture of the seven arm joints that every IK solve starts from."""
_DOWN = p.getQuaternionFromEuler([np.pi, 0.0, np.pi / 2])
"""End-effector orientation: the hand pointing down, its fingers opening along x (the way the
arm reaches), so that the hand, 0.2 m across the fingers, lies along the stem of the T
rather than across it."""


@dataclass(frozen=True)
class ReachCfg:
    """Physical, task and rendering constants of Reach (metres, seconds)."""

    half_size: float = 0.25
    """Half the side of the workspace (and of the image). The Panda reaches all of it with
    the hand pointing down at ``ee_height``: IK is within 5 mm of every target and within
    the joint limits (tested)."""
    ee_radius: float = 0.035
    """Radius of the fingers' cylinder, the only part of the arm that can touch the T:
    the bounding boxes of the closed fingers fit inside it (tested; 0.034 m). 4.5 px."""
    ee_height: float = 0.10
    """Height of the end-effector above the table top."""
    obstacle_height: float = 0.12
    """Height of the T: above the finger tips, below the hand (about 0.15 m up)."""
    base_xy: tuple[float, float] = (-0.5, 0.0)
    """Where the Panda's base stands: 0.25 m left of the workspace. At -0.45 the elbow
    (joint 4) went 0.11 rad past its limit near the base."""
    max_speed: float = 0.2
    """End-effector speed per axis at ``|a_i| = 1`` (m/s): 2 cm = 2.6 px per 0.1 s step.
    Faster and a step jumps most of a pocket's width (0.1 m); slower and trajectories of the
    50-step dataset cover little of the workspace."""
    control_dt: float = 0.1
    """Seconds per env step."""
    substeps: int = 24
    """PyBullet steps per env step: the fingers may sink about one substep's motion (1 mm)
    into the T before the contact pushes them out."""
    motor_force: float = 1000.0
    """Joint motor force limit of the end-effector's prismatic joints."""
    goal_tol: float = 0.02
    """Success radius around the goal (2.6 px): one max step per axis, a fifth of a pocket."""
    max_steps: int | None = None
    """Truncation limit; None takes the environment's appendix Table 6 limit
    (``envs.STEP_LIMITS``)."""
    image_size: int = 64
    """Observation height and width in pixels."""
    grid_cells: int = 128
    """Cells per side of the configuration grid behind ``geodesic_distance`` (3.9 mm)."""
    solvable_fraction: float = 0.8
    """Hard test cases are kept only if their geodesic is at most this fraction of
    ``default_max_steps * max_step`` (always true here: geodesics are under 0.6 m)."""
    ik_iterations: int = 100
    """PyBullet IK iterations per solve (residual threshold 1e-5 m)."""

    @property
    def max_step(self) -> float:
        """Largest displacement per axis in one env step (m)."""
        return self.max_speed * self.control_dt


# The Panda drawn as capsules between link frame origins (``getLinkState``'s world link frame
# positions; -1 is the base): (from, to, radius in m, drawn as hand?)
_CAPSULES: tuple[tuple[int, int, float, bool], ...] = (
    (-1, 0, 0.08, False),  # base column
    (1, 2, 0.06, False),  # upper arm, shoulder to link 3
    (2, 3, 0.06, False),  # elbow offset
    (3, 4, 0.055, False),  # forearm to the wrist
    (5, 6, 0.05, False),  # wrist offset to link 7
    (6, 7, 0.045, True),  # link 7 down to the flange
    (PANDA_HAND_LINK, PANDA_EE_LINK, 0.025, True),  # closed fingers
)
_HAND_HALF_SPAN = 0.075
"""Half length of the hand's capsule across the finger axis (the hand is 0.2 m wide)."""
_HAND_RADIUS = 0.03


class ReachEnv(SlidingBodyEnv):
    """Reach: the Panda's end-effector round a T on a table, observed top-down.

    Positions in the ``PlanarSceneEnv`` API are end-effector positions (x, y) in metres:
    ``sample_free_positions`` draws positions where the fingers clear the T and the
    workspace edge, ``geodesic_distance`` is the shortest such path (the fingers a disc of
    ``ee_radius``), ``render_state(pos)`` draws the arm with its end-effector at pos.

    Difficulties: "hard" (default) start and goal in opposite pockets of the T; "easy" a goal
    3-10 cm away in straight-line reach.
    """

    name = "Reach"
    difficulties = ("easy", "hard")
    cfg_class = ReachCfg
    position_noun = "end-effector position"
    easy_distance = (0.03, 0.1)
    CROSSBAR: ClassVar[tuple[float, ...]] = (0.09, 0.0, 0.02, 0.15, 0.0)
    """(cx, cy, half_w, half_h, theta) of the T's bar along y."""
    STEM: ClassVar[tuple[float, ...]] = (-0.03, 0.0, 0.10, 0.02, 0.0)
    """The T's stem along x, from the crossbar towards the robot."""

    def __init__(self, render_mode: str | None = None, cfg: ReachCfg | None = None,
                 **overrides: Any):
        self._kin = -1  # kinematics client: the Panda for IK, never stepped
        self._camera = -1  # lazily: the Panda's meshes and the T for pybullet_image()
        super().__init__(render_mode=render_mode, cfg=cfg, **overrides)
        self._kin = p.connect(p.DIRECT)
        self._panda = self._load_panda(self._kin, meshes=False)
        self._limits = [p.getJointInfo(self._panda, j, physicsClientId=self._kin)[8:10]
                        for j in range(7)]

    # -- scene ----------------------------------------------------------------------------
    def _obstacles(self, context: np.ndarray | None) -> np.ndarray:
        return np.array([self.CROSSBAR, self.STEM])

    def _free_xy(self, points: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """Whether the fingers' disc at each point (N, 2) clears the obstacles and the
        workspace edge (touching allowed): (N,) bool, exact."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        r, H = self.cfg.ee_radius, self.cfg.half_size
        clear = rect_signed_distance(pts, obstacles).min(axis=1) >= r
        return clear & (np.abs(pts).max(axis=1) <= H - r)

    def _free(self, points: np.ndarray, scene: Scene) -> np.ndarray:
        return self._free_xy(points, scene.obstacles)

    def _segment_free(self, a: np.ndarray, b: np.ndarray, scene: Scene) -> bool:
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.002)) + 1)  # every 2 mm
        t = np.linspace(0.0, 1.0, n)[:, None]
        return bool(self._free(a + t * (b - a), scene).all())

    def _position_box(self) -> tuple[Any, Any]:
        H, r = self.cfg.half_size, self.cfg.ee_radius
        return -H + r, H - r

    def _make_grid(self, obstacles: np.ndarray) -> ConfigGrid:
        obstacles = np.asarray(obstacles, dtype=np.float64)
        return ConfigGrid(obstacles, self.cfg.half_size, self.cfg.ee_radius,
                          self.cfg.grid_cells, free=lambda pts: self._free_xy(pts, obstacles))

    def pockets(self) -> list[tuple[float, float, float, float]]:
        """End-effector boxes (xmin, xmax, ymin, ymax) of the pockets below (y < 0) and above
        (y > 0) the stem: between the stem's end and the crossbar, inside the crossbar's
        length."""
        r = self.cfg.ee_radius
        bx, _, bw, bh, _ = self.CROSSBAR
        sx, _, sw, sh, _ = self.STEM
        x0, x1 = sx - sw, bx - bw - r
        return [(x0, x1, -bh, -sh - r), (x0, x1, sh + r, bh)]

    def _sample_hard(self, rng: np.random.Generator, difficulty: str,
                     scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
        a, b = (self._uniform_box(rng, box) for box in self.pockets())
        return (a, b) if rng.random() < 0.5 else (b, a)

    # -- physics ------------------------------------------------------------------------------
    def _body_shapes(self) -> tuple[int, int]:
        """The fingers' cylinder: collision and visual shape ids (visual -1 without
        visuals)."""
        cid, r = self._client, self.cfg.ee_radius
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=0.3, physicsClientId=cid)
        vis = (p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=0.3,
                                   rgbaColor=[c / 255 for c in HAND_RGB] + [1],
                                   physicsClientId=cid) if self._visuals else -1)
        return col, vis

    # -- the Panda ------------------------------------------------------------------------------
    def _load_panda(self, cid: int, meshes: bool) -> int:
        """The Panda on the table; without meshes (IK only) it loads in milliseconds."""
        flags = 0 if meshes else p.URDF_IGNORE_VISUAL_SHAPES | p.URDF_IGNORE_COLLISION_SHAPES
        bx, by = self.cfg.base_xy
        return p.loadURDF(f"{pybullet_data.getDataPath()}/{PANDA_URDF}", [bx, by, 0.0],
                          useFixedBase=True, flags=flags, physicsClientId=cid)

    def arm_configuration(self, pos: np.ndarray) -> np.ndarray:
        """The Panda's seven joint angles (7,) float64 that put the end-effector at ``pos``
        (2,), hand pointing down: IK from ``PANDA_REST``, so a function of ``pos`` alone."""
        p.resetJointStatesMultiDof(self._panda, list(range(7)), [[q] for q in PANDA_REST],
                                   physicsClientId=self._kin)
        target = [float(pos[0]), float(pos[1]), self.cfg.ee_height]
        # plain damped least squares: PyBullet's null-space variant (limits, rest poses)
        # converged to within 30 mm only, and it ignores limit arrays of 7 (it wants 9)
        q = p.calculateInverseKinematics(
            self._panda, PANDA_EE_LINK, target, _DOWN, maxNumIterations=self.cfg.ik_iterations,
            residualThreshold=1e-5, physicsClientId=self._kin)
        return np.asarray(q[:7], dtype=np.float64)

    def link_frames(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions (12, 3) and rotation matrices (12, 3, 3) of the Panda's link frames
        with the end-effector at ``pos``; index 11 is the end-effector."""
        cid, body = self._kin, self._panda
        p.resetJointStatesMultiDof(body, list(range(7)),
                                   [[q] for q in self.arm_configuration(pos)],
                                   physicsClientId=cid)
        states = p.getLinkStates(body, list(range(12)), computeForwardKinematics=True,
                                 physicsClientId=cid)
        xyz = np.array([s[4] for s in states])
        rot = np.array([np.reshape(p.getMatrixFromQuaternion(s[5]), (3, 3)) for s in states])
        return xyz, rot

    def _arm_capsules(self, pos: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The drawn Panda in drawing order, the lowest capsule first but the hand last, so
        that the wrist above it never hides the end-effector: ends a, b (M, 3), radii (M,),
        is-hand (M,)."""
        xyz, rot = self.link_frames(pos)
        frames = np.vstack([xyz, [[*self.cfg.base_xy, 0.0]]])  # index -1: the base
        i, j, radius, hand = (np.array(v) for v in zip(*_CAPSULES))
        across = rot[PANDA_HAND_LINK][:, 1] * _HAND_HALF_SPAN  # the fingers open along its y
        centre = xyz[PANDA_HAND_LINK]
        a = np.vstack([frames[i], centre - across])
        b = np.vstack([frames[j], centre + across])
        radius = np.append(radius, _HAND_RADIUS)
        hand = np.append(hand, True)
        order = np.lexsort((np.maximum(a[:, 2], b[:, 2]), hand))
        return a[order], b[order], radius[order], hand[order]

    # -- state and images ----------------------------------------------------------------
    @property
    def ee_position(self) -> np.ndarray:
        """(2,) float64 true end-effector position."""
        return self._pos.copy()

    def render_state(self, pos: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """The observation with the end-effector at ``pos`` (2,): (64, 64, 3) uint8, the arm
        anti-aliased, higher capsules drawn over lower ones. Pure: does not touch the
        simulation (it poses the separate kinematics Panda)."""
        img = self._current_or(context).background.astype(np.float32)
        H, S = self.cfg.half_size, self.cfg.image_size
        for a, b, radius, hand in zip(*self._arm_capsules(pos)):
            rows, cols, cov = capsule_coverage(a[:2], b[:2], radius, H, S)
            if hand:
                rgb = np.asarray(HAND_RGB, np.float32)
            else:  # lighter the higher: a depth cue from above
                t = np.clip((0.5 * (a[2] + b[2]) - 0.1) / 0.6, 0.0, 1.0)
                rgb = (ARM_LOW_RGB + t * (ARM_HIGH_RGB - ARM_LOW_RGB)).astype(np.float32)
            img[rows, cols] += cov[..., None] * (rgb - img[rows, cols])
        return np.rint(img).astype(np.uint8)

    def render_labels(self, pos: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """Raster label image (64, 64) uint8 at the pixel centres: 0 table, 1 T, 2 arm, 3 hand
        (link 7 down to the finger tips)."""
        lab = self._current_or(context).labels.copy()
        for a, b, radius, hand in zip(*self._arm_capsules(pos)):
            rows, cols, d = capsule_distances(a[:2], b[:2], radius, self.cfg.half_size,
                                              self.cfg.image_size)
            lab[rows, cols][d <= radius] = LABEL_HAND if hand else LABEL_ARM
        return lab

    def _camera_world(self) -> tuple[int, int, list[int]]:
        """The camera client (created on first use): table, T and the Panda with its meshes."""
        if self._camera < 0:
            cid = self._camera = p.connect(p.DIRECT)
            H, h = self.cfg.half_size, self.cfg.obstacle_height
            table = p.createVisualShape(p.GEOM_BOX, halfExtents=[H, H, 0.005],
                                        rgbaColor=[c / 255 for c in BACKGROUND_RGB] + [1],
                                        physicsClientId=cid)
            p.createMultiBody(0, -1, table, [0, 0, -0.005], physicsClientId=cid)
            self._camera_t = []
            for cx, cy, hw, hh, th in self._obstacles(None):
                half = [hw, hh, h / 2]
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
                vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half,
                                          rgbaColor=[c / 255 for c in OBSTACLE_RGB] + [1],
                                          physicsClientId=cid)
                self._camera_t.append(p.createMultiBody(
                    0, col, vis, [cx, cy, h / 2], p.getQuaternionFromEuler([0, 0, th]),
                    physicsClientId=cid))
            self._camera_panda = self._load_panda(cid, meshes=True)
        return self._camera, self._camera_panda, self._camera_t

    def _pose_camera_panda(self, pos: np.ndarray) -> tuple[int, int, list[int]]:
        cid, panda, t_ids = self._camera_world()
        for j, q in enumerate(self.arm_configuration(pos)):
            p.resetJointState(panda, j, q, physicsClientId=cid)
        return cid, panda, t_ids

    def arm_clearance(self, pos: np.ndarray) -> float:
        """Smallest distance (m) between the T and the Panda's collision meshes other than the
        fingers, with the end-effector at ``pos`` (2,). Positive: only the fingers, which the
        simulation models, can touch the T."""
        cid, panda, t_ids = self._pose_camera_panda(pos)
        gap = np.inf
        for link in range(-1, 9):  # base .. hand; 9 and 10 are the fingers
            for t in t_ids:
                pts = p.getClosestPoints(panda, t, 1.0, linkIndexA=link, physicsClientId=cid)
                gap = min([gap] + [c[8] for c in pts])
        return float(gap)

    def finger_extent(self, pos: np.ndarray) -> float:
        """Largest horizontal distance (m) from the end-effector of the fingers' collision
        meshes (their bounding boxes below the T's top)."""
        cid, panda, _ = self._pose_camera_panda(pos)
        ee = np.array(p.getLinkState(panda, PANDA_EE_LINK, computeForwardKinematics=True,
                                     physicsClientId=cid)[4])
        out = 0.0
        for link in (9, 10):
            lo, hi = (np.array(v) for v in p.getAABB(panda, link, physicsClientId=cid))
            corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
            out = max(out, float(np.linalg.norm(corners - ee[:2], axis=1).max()))
        return out

    def pybullet_image(self) -> tuple[np.ndarray, np.ndarray]:
        """PyBullet's own top-down camera image (ER_TINY_RENDERER) of the Panda's meshes, the
        table and the T, end-effector at the current position: rgb (64, 64, 3) uint8 and
        labels (64, 64) uint8 (0 table, 1 T, 2 arm, 3 link 7, hand and fingers). About 40 ms."""
        cid, panda, t_ids = self._pose_camera_panda(self._pos)
        rgb, seg = self.top_down_camera(cid, self.cfg.half_size, self.cfg.image_size,
                                        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
        body, link = seg & ((1 << 24) - 1), (seg >> 24) - 1
        labels = np.zeros(seg.shape, np.uint8)
        labels[(seg >= 0) & np.isin(body, t_ids)] = LABEL_OBSTACLE
        labels[(seg >= 0) & (body == panda)] = LABEL_ARM
        labels[(seg >= 0) & (body == panda) & (link >= 6)] = LABEL_HAND
        return rgb, labels

    def close(self) -> None:
        for attr in ("_kin", "_camera"):
            cid = getattr(self, attr, -1)
            if cid >= 0:
                try:
                    p.disconnect(physicsClientId=cid)
                except p.error:  # already gone
                    pass
                setattr(self, attr, -1)
        super().close()
