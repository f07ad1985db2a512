"""PlanarArm (appendix B): a 2-DOF planar arm under joint velocity control, steered to a goal
configuration among disc obstacles that the context places. PyBullet simulates the arm and
its contacts; the 64x64 top-down image is rasterised in numpy (docs/ENVIRONMENTS.md).

- The arm: base at the centre of the ``[-2, 2]^2`` workspace, links of 1.0 and 0.8 (capsules
  of half-width 0.1, 3.2 px thick), revolute joints about z. q1 (base) is measured from +x,
  q2 (elbow) relative to link 1, both counter-clockwise, limits ``|q1| <= 0.85 pi``,
  ``|q2| <= 2.7`` (the base cannot wrap round; the elbow cannot fold onto link 1).
- Action ``a`` in ``[-1, 1]^2``: joint velocities ``a * max_speed`` (1.5 rad/s) for one
  control step of 0.1 s, i.e. at most 0.15 rad per joint per step, simulated in 24 substeps.
- Context: 3 disc obstacles ``(cx, cy, r)`` (9 floats), every one beyond the elbow's reach,
  so link 1 never touches them and a folded arm (``|q2| >= 2``: all of link 2 within 1.0 of
  the base) passes them all: the arm gets past an obstacle by folding its elbow. Discs, not
  boxes, because the capsule-disc collision test is exact and cheap (configuration grid).
- State ``info["state"]``: (q1, q2, context) float32. Success: both joint angles within
  ``goal_tol`` = 0.1 rad of the goal's; reward ``-||q - q_goal||``.
- Hard test cases: start and goal configurations at least pi/2 apart in q1, both reaching
  out (``|q2| <= 1.5``), both in the main connected component of the free configuration
  space, the straight joint-space segment between them blocked by an obstacle, and the grid
  geodesic (a shortest path on the true configuration space) within the step budget.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as p

from envs.geometry import (
    ConfigGrid,
    capsule_coverage,
    capsule_distances,
    rasterise_discs,
    segment_distances,
)
from envs.planar import CONTROLLED_RGB, LABEL_OBSTACLE, OBSTACLE_RGB, PlanarSceneEnv, Scene

LINK1_RGB = CONTROLLED_RGB
LINK2_RGB = (245, 150, 30)
LABEL_LINK1, LABEL_LINK2 = 2, 3


@dataclass(frozen=True)
class PlanarArmCfg:
    """Physical, task and rendering constants of PlanarArm. Angles in radians, lengths in
    workspace units (the image shows ``[-workspace_half, workspace_half]^2``)."""

    half_size: float = float(np.pi)
    """Half the side of the state box ``[-pi, pi]^2`` of (q1, q2), which the configuration
    grid and the dataset coverage cover (q2 is narrowed to ``q2_limit`` inside it)."""
    workspace_half: float = 2.0
    """Half the side of the imaged workspace: 16 px per unit at 64 px."""
    link_lengths: tuple[float, float] = (1.0, 0.8)
    """Base-elbow and elbow-tip lengths. Their sum plus the half-width (1.9) stays inside
    the image."""
    link_half_width: float = 0.1
    """Capsule radius of both links: 3.2 px thick. Thinner and the links become hard to see
    (and to encode) at 64 px; thicker and they hide the obstacles they pass."""
    q1_limit: float = float(0.85 * np.pi)
    """Base joint limit (|q1|, 153 degrees). Not pi: at q1 = +pi and -pi the arm points the
    same way and the two images are identical, so a model that sees only images cannot know
    that the base may not turn through there, and plans through the seam into the limit
    (measured on validation cases: docs/MODELS.md, "PlanarArm"). With 0.85 pi the two limit
    postures lie 54 degrees apart and no data transition crosses the gap between them."""
    q2_limit: float = 2.7
    """Elbow joint limit (|q2|). Near pi link 2 would lie on link 1 and the image would no
    longer tell the two configurations apart."""
    max_speed: float = 1.5
    """Joint speed at ``|a_i| = 1`` (rad/s): 0.15 rad per step, the tip then moves up to
    0.27 units (4.3 px) through q1. Faster and a step jumps more than a link width near the
    tip; slower and the 75-step limit gets tight for the long ways round."""
    control_dt: float = 0.1
    """Seconds per env step."""
    substeps: int = 24
    """PyBullet steps per env step; the links may sink about one substep's motion into an
    obstacle before the contact pushes them out (0.011 units at the tip)."""
    motor_force: float = 1000.0
    """Joint motor torque limit: enough to reach the commanded velocity in one substep."""
    goal_tol: float = 0.1
    """Success when both |q_i - goal_i| <= goal_tol (rad): 2/3 of a max step, the tip
    within about 0.18 units (2.9 px) of the goal's."""
    max_steps: int | None = None
    """Truncation limit; None takes the environment's appendix Table 6 limit
    (``envs.STEP_LIMITS``)."""
    image_size: int = 64
    """Observation height and width in pixels."""
    grid_cells: int = 128
    """Cells per side of the (q1, q2) grid behind ``geodesic_distance`` (0.049 rad)."""
    grid_clearance: float = 0.02
    """The grid counts a configuration as free only if the arm clears every obstacle by this
    much, so its shortest paths keep off the obstacles' edges: with 0 the geodesic controller
    stalled against an obstacle in 1 of 50 hard cases, with 0.02 in none. Larger and the
    passages near an obstacle narrow; starts and goals themselves only need to be free."""
    solvable_fraction: float = 0.8
    """Hard test cases are kept only if their joint-space geodesic is at most this fraction
    of ``default_max_steps * max_step`` (9 rad)."""

    @property
    def max_step(self) -> float:
        """Largest change of one joint angle in one env step (rad)."""
        return self.max_speed * self.control_dt


def forward_kinematics(q: np.ndarray, lengths: tuple[float, float]
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and tip positions of configurations q (N, 2): two (N, 2) float64 arrays."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
    l1, l2 = lengths
    elbow = l1 * np.stack([np.cos(q[:, 0]), np.sin(q[:, 0])], axis=1)
    tip = elbow + l2 * np.stack([np.cos(q[:, 0] + q[:, 1]), np.sin(q[:, 0] + q[:, 1])], axis=1)
    return elbow, tip


def arm_clearance(q: np.ndarray, discs: np.ndarray, lengths: tuple[float, float],
                  half_width: float) -> np.ndarray:
    """Smallest gap between the arm's two capsules and the discs: q (N, 2), discs (K, 3) ->
    (N,) float64, negative when the arm intersects a disc (exact)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
    discs = np.asarray(discs, dtype=np.float64).reshape(-1, 3)
    elbow, tip = forward_kinematics(q, lengths)
    base = np.zeros_like(elbow)
    gap = np.full(q.shape[0], np.inf)
    for cx, cy, r in discs:
        c = np.array([cx, cy])
        d = np.minimum(segment_distances(c, base, elbow)[0],
                       segment_distances(c, elbow, tip)[0])
        gap = np.minimum(gap, d - r - half_width)
    return gap


class PlanarArmEnv(PlanarSceneEnv):
    """PlanarArm: the 2-DOF arm among 3 disc obstacles (the context), observed top-down.

    Positions in the ``PlanarSceneEnv`` API are joint configurations here: ``Task.start`` and
    ``Task.goal`` are (q1, q2), ``sample_free_positions`` draws collision-free
    configurations, ``geodesic_distance`` is the shortest collision-free joint-space path
    (radians, Euclidean in (q1, q2)) on the ``grid_cells`` grid, and ``render_state(q)``
    draws the arm at q.

    Difficulties: "hard" (default) as in the module docstring; "easy" a goal 0.3-1.0 rad
    away in joint space whose straight joint-space segment is collision-free.
    """

    name = "PlanarArm"
    difficulties = ("easy", "hard")
    cfg_class = PlanarArmCfg
    position_names = ("q1", "q2")
    position_noun = "arm configuration"
    N_OBSTACLES = 3
    RADIUS_RANGE = (0.15, 0.3)
    ELBOW_CLEARANCE = 0.05
    """Gap between the elbow's reach (L1 + half-width) and the nearest point of an obstacle."""
    MAX_CENTRE_DISTANCE = 1.7
    """Obstacle centres at most this far from the base, so each one blocks the outstretched
    arm (tip reach 1.8)."""
    MIN_SEPARATION = 0.1
    """Smallest gap between two obstacles."""
    MIN_BASE_ANGLE = float(np.pi / 2)
    """Smallest |q1(start) - q1(goal)| of a hard test case (appendix B)."""
    MAX_ELBOW_BEND = 1.5
    """Largest |q2| at the start and the goal of a hard test case: the tip is then at least
    1.32 from the base, out where the obstacles are, so the arm has to fold to get past one
    and unfold again. Folded starts or goals (up to ``q2_limit``) let the straight joint-space
    line clip an obstacle's end, and a controller slides round it: with them a straight-line
    controller solved 22 of 50 cases (docs/ENVIRONMENTS.md)."""
    MIN_MAIN_FRACTION = 0.9
    """A layout is kept only if the main connected component of the free configuration space
    holds at least this share of it."""
    context_names = tuple(f"o{k}_{f}" for k in range(3) for f in ("cx", "cy", "r"))

    # -- scene ----------------------------------------------------------------------------
    def _initial_context(self) -> np.ndarray | None:
        return self.sample_context(np.random.default_rng(0))

    def sample_context(self, rng: np.random.Generator) -> np.ndarray:
        """3 discs (cx, cy, r) flattened: r uniform in ``RADIUS_RANGE``, centre at a uniform
        angle and at a uniform distance from the base between the elbow's reach plus
        ``ELBOW_CLEARANCE`` plus r and ``MAX_CENTRE_DISTANCE``; discs at least
        ``MIN_SEPARATION`` apart; the free configuration space mostly connected."""
        cfg = self.cfg
        inner = cfg.link_lengths[0] + cfg.link_half_width + self.ELBOW_CLEARANCE
        for _ in range(1000):
            r = rng.uniform(*self.RADIUS_RANGE, self.N_OBSTACLES)
            rho = rng.uniform(inner + r, self.MAX_CENTRE_DISTANCE)
            phi = rng.uniform(-np.pi, np.pi, self.N_OBSTACLES)
            discs = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), r]).astype(np.float32)
            gaps = np.linalg.norm(discs[:, None, :2] - discs[None, :, :2], axis=-1) - (
                discs[:, None, 2] + discs[None, :, 2])
            if (gaps[np.triu_indices(self.N_OBSTACLES, 1)] < self.MIN_SEPARATION).any():
                continue
            grid = self._make_grid(discs.astype(np.float64))
            if grid.main_fraction < self.MIN_MAIN_FRACTION:
                continue
            ctx = discs.reshape(-1)
            self._scene_for(ctx, grid=grid)
            return ctx
        raise RuntimeError("could not sample a PlanarArm obstacle layout in 1000 tries")

    def _obstacles(self, context: np.ndarray | None) -> np.ndarray:
        return np.asarray(context, dtype=np.float64).reshape(self.N_OBSTACLES, 3)

    def _obstacle_labels(self, obstacles: np.ndarray) -> np.ndarray:
        return rasterise_discs(obstacles, self.cfg.workspace_half, self.cfg.image_size)

    # -- configuration space ----------------------------------------------------------------
    def _free_q(self, q: np.ndarray, discs: np.ndarray, clearance: float = 0.0) -> np.ndarray:
        """Whether each configuration (N, 2) is within the joint limits with the arm at least
        ``clearance`` from every disc: (N,) bool, exact."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
        cfg = self.cfg
        inside = (np.abs(q[:, 0]) <= cfg.q1_limit) & (np.abs(q[:, 1]) <= cfg.q2_limit)
        gap = arm_clearance(q, discs, cfg.link_lengths, cfg.link_half_width)
        return inside & (gap >= clearance)

    def _free(self, points: np.ndarray, scene: Scene) -> np.ndarray:
        return self._free_q(points, scene.obstacles)

    def _segment_free(self, a: np.ndarray, b: np.ndarray, scene: Scene) -> bool:
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        n = max(2, int(np.ceil(np.abs(b - a).max() / 0.01)) + 1)  # every 0.01 rad
        t = np.linspace(0.0, 1.0, n)[:, None]
        return bool(self._free_q(a + t * (b - a), scene.obstacles).all())

    def _position_box(self) -> tuple[Any, Any]:
        q1, q2 = self.cfg.q1_limit, self.cfg.q2_limit
        return np.array([-q1, -q2]), np.array([q1, q2])

    def _make_grid(self, obstacles: np.ndarray) -> ConfigGrid:
        discs = np.asarray(obstacles, dtype=np.float64)
        return ConfigGrid(np.zeros((0, 5)), self.cfg.half_size, 0.0, self.cfg.grid_cells,
                          free=lambda q: self._free_q(q, discs, self.cfg.grid_clearance))

    def _reached(self, pos: np.ndarray, goal: np.ndarray) -> bool:
        """Both joint angles within ``goal_tol`` of the goal's."""
        return bool(np.abs(np.asarray(pos) - np.asarray(goal)).max() <= self.cfg.goal_tol)

    def _sample_hard(self, rng: np.random.Generator, difficulty: str,
                     scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
        for _ in range(200):
            a, b = self.sample_free_positions(rng, 2, scene.context).astype(np.float64)
            if (abs(a[0] - b[0]) < self.MIN_BASE_ANGLE
                    or max(abs(a[1]), abs(b[1])) > self.MAX_ELBOW_BEND
                    or self._segment_free(a, b, scene)):
                continue
            return a, b
        return None

    # -- physics ------------------------------------------------------------------------------
    def _build_world(self) -> None:
        """(Re)create the PyBullet world: the obstacles as cylinders, the arm at ``_pos``."""
        self._set_physics()
        cid, cfg = self._client, self.cfg
        self._obstacle_ids = []
        for cx, cy, r in self._scene.obstacles:
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=float(r), height=0.2,
                                         physicsClientId=cid)
            vis = (p.createVisualShape(p.GEOM_CYLINDER, radius=float(r), length=0.2,
                                       rgbaColor=[c / 255 for c in OBSTACLE_RGB] + [1],
                                       physicsClientId=cid) if self._visuals else -1)
            body = p.createMultiBody(0, col, vis, [float(cx), float(cy), 0.0],
                                     physicsClientId=cid)
            p.changeDynamics(body, -1, lateralFriction=0.0, restitution=0.0,
                             physicsClientId=cid)
            self._obstacle_ids.append(body)
        w = cfg.link_half_width
        along_x = p.getQuaternionFromEuler([0, np.pi / 2, 0])  # capsules lie along local z
        cols, viss = [], []
        for length, rgb, z in zip(cfg.link_lengths, (LINK1_RGB, LINK2_RGB), (0.15, 0.2)):
            cols.append(p.createCollisionShape(
                p.GEOM_CAPSULE, radius=w, height=length, collisionFramePosition=[length / 2, 0, 0],
                collisionFrameOrientation=along_x, physicsClientId=cid))
            # link 2 drawn above link 1 in PyBullet's camera too (the raster's order)
            viss.append(p.createVisualShape(
                p.GEOM_CAPSULE, radius=w, length=length, visualFramePosition=[length / 2, 0, z],
                visualFrameOrientation=along_x, rgbaColor=[c / 255 for c in rgb] + [1],
                physicsClientId=cid) if self._visuals else -1)
        l1, l2 = cfg.link_lengths
        self._body_id = p.createMultiBody(
            baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
            basePosition=[0, 0, 0], linkMasses=[1.0, 1.0], linkCollisionShapeIndices=cols,
            linkVisualShapeIndices=viss, linkPositions=[[0, 0, 0], [l1, 0, 0]],
            linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[l1 / 2, 0, 0], [l2 / 2, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 1],
            linkJointTypes=[p.JOINT_REVOLUTE] * 2, linkJointAxis=[[0, 0, 1]] * 2,
            physicsClientId=cid)
        for link, limit in ((0, cfg.q1_limit), (1, cfg.q2_limit)):
            p.changeDynamics(self._body_id, link, lateralFriction=0.0, restitution=0.0,
                             linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                             jointLowerLimit=-limit, jointUpperLimit=limit, physicsClientId=cid)
            p.resetJointState(self._body_id, link, float(self._pos[link]), 0.0,
                              physicsClientId=cid)
        p.setJointMotorControlArray(self._body_id, [0, 1], p.VELOCITY_CONTROL,
                                    targetVelocities=[0.0, 0.0],
                                    forces=[cfg.motor_force] * 2, physicsClientId=cid)

    def _velocity(self, pos: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Joint velocities that stop at the joint limits within this step (PyBullet's own
        limit would let a joint overshoot by a few milliradians)."""
        hi = np.array([self.cfg.q1_limit, self.cfg.q2_limit])
        dt = self.cfg.control_dt
        return np.clip(v, (-hi - pos) / dt, (hi - pos) / dt)

    # -- state and images ----------------------------------------------------------------
    @property
    def joint_positions(self) -> np.ndarray:
        """(2,) float64 true joint angles (q1, q2)."""
        return self._pos.copy()

    def tip_positions(self, q: np.ndarray) -> np.ndarray:
        """Tip positions (N, 2) of configurations q (N, 2), for drawing paths."""
        return forward_kinematics(q, self.cfg.link_lengths)[1]

    def _links(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Starts (2, 2) and ends (2, 2) of the segments of link 1 and link 2 at q (2,)."""
        elbow, tip = forward_kinematics(q, self.cfg.link_lengths)
        return np.stack([np.zeros(2), elbow[0]]), np.stack([elbow[0], tip[0]])

    def render_state(self, pos: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """The observation with the arm at configuration ``pos`` (q1, q2) in ``context``
        (None: current): (64, 64, 3) uint8, links anti-aliased (link 2 over link 1). Pure."""
        img = self._current_or(context).background.copy()
        cfg = self.cfg
        for a, b, rgb in zip(*self._links(pos), (LINK1_RGB, LINK2_RGB)):
            rows, cols, cov = capsule_coverage(a, b, cfg.link_half_width, cfg.workspace_half,
                                               cfg.image_size)
            patch = img[rows, cols].astype(np.float32)
            patch += cov[..., None] * (np.asarray(rgb, np.float32) - patch)
            img[rows, cols] = np.rint(patch).astype(np.uint8)
        return img

    def render_labels(self, pos: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """Raster label image (64, 64) uint8 at the pixel centres: 0 background, 1 obstacle,
        2 link 1, 3 link 2."""
        lab = self._current_or(context).labels.copy()
        w = self.cfg.link_half_width
        for a, b, label in zip(*self._links(pos), (LABEL_LINK1, LABEL_LINK2)):
            rows, cols, d = capsule_distances(a, b, w, self.cfg.workspace_half,
                                              self.cfg.image_size)
            lab[rows, cols][d <= w] = label
        return lab

    def pybullet_image(self) -> tuple[np.ndarray, np.ndarray]:
        """PyBullet's own top-down camera image of the current world (ER_TINY_RENDERER):
        rgb (64, 64, 3) uint8 and labels (64, 64) uint8 like ``render_labels``."""
        if not self._visuals:
            self._visuals = True
            self._build_world()
        rgb, seg = self.top_down_camera(self._client, self.cfg.workspace_half,
                                        self.cfg.image_size,
                                        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
        body, link = seg & ((1 << 24) - 1), (seg >> 24) - 1
        labels = np.zeros(seg.shape, np.uint8)
        labels[(seg >= 0) & np.isin(body, self._obstacle_ids)] = LABEL_OBSTACLE
        labels[(seg >= 0) & (body == self._body_id) & (link == 0)] = LABEL_LINK1
        labels[(seg >= 0) & (body == self._body_id) & (link == 1)] = LABEL_LINK2
        return rgb, labels
