"""Cable and CableParam (appendix B): the loose end of a deformable cable is moved in the plane
around cylindrical posts until the cable's segments reach a goal configuration. Simulated with
MuJoCo's cable model (``<composite type="cable">`` with the ``mujoco.elasticity.cable``
plugin) in place of the paper's AGX Dynamics, observed as 64x64 RGB images from an own
offscreen renderer. docs/ENVIRONMENTS.md gives the reasons and the measurements.

=================  ====================================================================
short name         posts (``info["state"]``)
=================  ====================================================================
``Cable``          4 fixed posts in a 2 x 2 block; state: the 20 segment centres (40)
``CableParam``     2 posts at random x-y positions, one above and one below the anchor's
                   line (the context); state: the segment centres, then the posts
                   (x0, y0, x1, y1): 44 floats
=================  ====================================================================

- The scene is the table top ``[-0.25, 0.25]^2`` m, exactly the image (7.8 mm a pixel). One
  end of a 0.40 m cable (20 capsule segments, radius 9 mm) is pinned at the anchor
  (-0.20, 0), free to turn; the other, the driven end, is held by a small body on two slide
  joints (the red disc). The cable's first segment hangs on that body's own ball joint, so
  the driven end cannot come loose; the anchor is a ``connect`` constraint.
- Action ``a`` in ``[-1, 1]^2``: the driven end's velocity ``a * max_speed`` (0.25 m/s, 2.5 cm
  per axis per 0.1 s step), through velocity actuators whose force is limited to
  ``end_force`` (1 N). The limit is what keeps the cable out of the posts: a stiff hold
  pulls it through them (docs/SPEED.md "Prototype measurements"); a force-limited end
  stops when the cable is caught.
- Posts are vertical capsules (exact capsule-capsule contacts; MuJoCo's cylinder contacts
  are approximate and let the cable through) on bodies of their own (moved through
  ``body_pos``), frictionless, with a 4 mm contact margin; invisible walls just outside the
  image keep the cable in view; the cable does not collide with itself (it may cross itself,
  as a cable on a table slides over itself). No gravity: each segment is held in the plane
  z = 0 by an equality constraint on a tendon to a point 10 km above it, which leaves the
  in-plane motion free (a floor with gravity holds the cable too, at twice the cost).
- Test cases (appendix B): start and goal are two distinct predefined configurations, each
  followed by ``random_steps`` (10) uniform random actions and ``settle_steps`` (2) still
  ones. A predefined configuration is the cable laid along a smooth curve from the anchor
  through via points (``CONFIGS``; CableParam places them relative to its posts) and left
  to settle with the end held. A case is kept if the retrace controller (``rollout``)
  solves it within 50 steps; CableParam keeps only cases whose ends are at least 75 mm apart
  and in which the end's straight move to the goal's would wind the cable round the posts
  otherwise than the goal (``homotopy_word``). Success: the mean distance between the
  segment centres and the goal's is at most ``goal_tol`` (15 mm); terminated on success,
  truncated at 50 steps (Table 6); reward minus that distance.

mujoco is imported when an environment is made, so ``import envs`` works without it.
"""

from __future__ import annotations

import atexit
import dataclasses
import logging
import os
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from envs.base import ImageEnvMixin, Task
from envs.controllers import RolloutResult as _RolloutResult

logger = logging.getLogger(__name__)

INSTALL_HINT = ("the cable environments (Cable, CableParam) need mujoco 3.x with its bundled "
                "elasticity plugin: pip install 'mujoco>=3.1'; render offscreen with "
                "MUJOCO_GL=egl (the default here) or osmesa")

Point = tuple[float, float]
CONFIGS: dict[str, tuple[Point, ...]] = {
    "mid": ((-0.08, 0.0), (0.04, 0.0), (0.18, 0.015)),
    "mid_up": ((-0.08, 0.0), (0.04, 0.0), (0.13, 0.12)),
    "mid_down": ((-0.08, 0.0), (0.04, 0.0), (0.13, -0.12)),
    "over": ((-0.08, 0.11), (0.04, 0.11), (0.15, 0.08)),
    "under": ((-0.08, -0.11), (0.04, -0.11), (0.15, -0.08)),
    "between_up": ((-0.08, 0.0), (-0.02, 0.0), (-0.02, 0.16)),
    "between_down": ((-0.08, 0.0), (-0.02, 0.0), (-0.02, -0.16)),
    "over_mid": ((-0.08, 0.11), (-0.02, 0.04), (0.04, 0.0), (0.15, 0.0)),
    "under_mid": ((-0.08, -0.11), (-0.02, -0.04), (0.04, 0.0), (0.15, 0.0)),
}
"""Cable's predefined configurations: via points (m) of the curve the cable is laid along
from the anchor (cut at the cable's length, or continued straight to it). Left column of
posts at x = -0.08, right column at 0.04, rows at y = +-0.06: "mid" runs between the rows,
"over"/"under" above or below all posts, "between_*" out between the columns, "*_mid" over
(under) the left column and back through the middle of the right one."""

_LIVE: weakref.WeakSet[CableEnv] = weakref.WeakSet()
_AT_EXIT: list[bool] = []


def _close_live_envs() -> None:
    """Free every renderer before EGL is torn down (as envs.metaworld_tasks does): a GL
    context freed after that prints harmless but noisy EGLError tracebacks at exit."""
    for env in list(_LIVE):
        env.close()


def _import_mujoco() -> Any:
    """The mujoco module, or ImportError saying what to install."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco loads GL
    try:
        import mujoco
    except (ImportError, OSError) as e:  # OSError: a broken mujoco install (missing .so)
        raise ImportError(f"{INSTALL_HINT} ({type(e).__name__}: {e})") from e
    return mujoco


@dataclass(frozen=True)
class CableDataPolicyCfg:
    """Where the data episodes start. Each starts at a predefined configuration drawn
    uniformly; a ``lead_in_share`` of them then move the cable, unrecorded, for a uniform
    number of steps in [0, ``lead_in_max``] with the retrace controller towards another
    configuration drawn uniformly, so that recorded episodes also start on the way between
    two configurations, which random steps from a configuration rarely reach (docs/MODELS.md,
    "Cable: the data between the configurations"). The recorded steps are uniform random
    actions either way."""

    lead_in_max: int = 30
    """Most lead-in steps (the retrace controller needs 14-34 steps between two
    configurations on Cable's validation cases; CableParam takes the same, not measured
    there). 0: every episode starts at a configuration (the datasets from before this
    setting)."""
    lead_in_share: float = 0.5
    """Share of episodes that take the lead-in; read only where ``lead_in_max`` > 0."""


@dataclass(frozen=True)
class CableCfg:
    """Physical, task and rendering constants of the cable environments (SI units)."""

    half_size: float = 0.25
    """Half the side of the table top the image shows: 7.8 mm a pixel at 64 px."""
    anchor: tuple[float, float] = (-0.20, 0.0)
    """Where the fixed end is pinned (drawn as a grey square)."""
    length: float = 0.40
    """Cable length: the end reaches 0.2 m right of the centre, and a cable laid over or
    under all posts still ends right of them. Longer and the cable lies in slack loops that
    the end's position barely determines; shorter and it cannot get round the posts."""
    segments: int = 20
    """Capsules of the cable (2 cm each, the post's radius, so a cable laid round a post
    stays round; each segment adds about 4 % to the step time)."""
    cable_radius: float = 0.009
    """2.3 px thick at 64 px: thinner and the cable breaks up in the image."""
    post_radius: float = 0.02
    """Posts are 5 px discs."""
    end_radius: float = 0.013
    """The driven end's disc (3.3 px), drawn over the cable; it collides with the posts."""
    self_collision: bool = False
    """Whether the cable's segments collide with each other (neighbours never do). Off: the
    cable may lie across itself, as a cable on a table slides over itself, and the driven
    end may cross it. On, the retrace controller solved 20 of 24 drawn Cable cases (50 of 63
    off), but a cable pushed back on itself can fold up round the end and pin it."""
    bend: float = 2e5
    """Young's modulus of the cable plugin (Pa): bending stiffness E I = 1.0e-3 N m^2, a soft
    rubber tube. Stiffer and the force-limited end can no longer bend it round a post."""
    twist: float = 2e5
    """Shear modulus of the cable plugin (Pa)."""
    joint_damping: float = 0.002
    """Damping of the cable's joints (N m s/rad): with the bending stiffness of one joint
    (0.05 N m/rad) a bend relaxes with a time constant of 0.04 s; the whole cable, bent
    widely, takes longer (after a stop its fastest segment moves a median 4.8, 2.4, 1.9 mm in
    the next three still steps). More damping and the force-limited end drags it slowly."""
    density: float = 2000.0
    """Cable density (kg/m^3): 11 g a segment. MuJoCo's soft contacts scale with the mass, so
    a lighter cable sinks deeper into a post under the same tension."""
    end_mass: float = 0.03
    """Mass of the driven end (kg)."""
    end_force: float = 1.0
    """Force limit of the driven end's actuators (N): the largest tension the end can put on
    the cable. Larger and a caught cable sinks deeper into the posts (and, without a limit,
    is pulled through them); smaller and the end is slow to get going (it drags 0.22 kg of
    cable: from rest it covers 15-20 of a commanded 25 mm in the first step at 1 N, 11-18 at
    0.7 N; then the full 25)."""
    end_gain: float = 20.0
    """Velocity actuator gain (N s/m): full force at 3.5 cm/s of velocity error."""
    max_speed: float = 0.25
    """Driven-end speed per axis at ``|a_i| = 1`` (m/s): 2.5 cm a step, about 3 px."""
    control_dt: float = 0.1
    """Seconds per env step."""
    timestep: float = 0.005
    """MuJoCo timestep (20 substeps a step, implicitfast integrator). Contacts are soft with
    a time constant of two timesteps, so a segment hitting a post at speed v sinks about
    v * 0.01 s into it; ``contact_margin`` takes that up."""
    contact_margin: float = 0.004
    """Posts push the cable and the end away from this distance on, so the contacts' own
    softness (a few mm at the speeds a swinging cable reaches) is spent before the surfaces
    touch (docs/ENVIRONMENTS.md: with 0 the cable reached 5 mm into a post, with 4 mm at
    most 1.2 mm). A cable at rest lies this far (half a pixel) from a post."""
    goal_tol: float = 0.015
    """Success when the mean distance of the segment centres from the goal's is at most this
    (2 px; a segment is 2.6 px long). Starts are 34-231 mm from their goals; the straight-line
    controller ends a median 66 mm (Cable) and 122 mm (CableParam) off, the cable round the
    wrong side of a post; the retrace controller gets within it (docs/ENVIRONMENTS.md)."""
    random_steps: int = 10
    """Uniform random actions after a predefined configuration, for a test case's start and
    goal (appendix B)."""
    settle_steps: int = 2
    """Still steps after them, so start and goal are (nearly) at rest."""
    lay_settle_steps: int = 5
    """Still steps after the cable is laid along a configuration's curve (which is not an
    equilibrium: the cable straightens a little and comes to rest against the posts)."""
    max_steps: int | None = None
    """Truncation limit; None takes the environment's appendix Table 6 limit
    (``envs.STEP_LIMITS``)."""
    image_size: int = 64
    """Observation height and width in pixels."""
    msaa_samples: int = 4
    """Multisampling of the offscreen buffer: without it the 2.3 px cable is aliased."""
    draw_radius: float | None = None
    """Radius the cable is drawn with (m; None: ``cable_radius``); its contacts keep
    ``cable_radius``. Wider, a segment's move of a centimetre changes more pixels; keep it
    at most ``end_radius``, so that the end's disc stays in view over the cable."""
    draw_gradient: bool = False
    """Draw the cable's segments in a colour ramp from the anchor (orange) to the driven end
    (green) rather than in one colour, so the image tells which part of the cable lies where
    (where it crosses itself, too)."""
    quasi_static: bool = False
    """Bring the cable to rest at the end of every step (all velocities set to zero after the
    step's substeps), as a cable dragged over a table with friction is. Without it the
    cable keeps moving between steps, and a frame does not tell how: under the same action
    from the same shape, with and without the velocities the last steps left, the segments
    end a mean 3.9 mm apart, against 7.0 mm of motion a step (docs/ENVIRONMENTS.md, "The
    cable's hidden motion"), so a model of one image cannot predict the next."""
    max_tries: int = 200
    """Draws per test case (or layout) before ``sample_task`` (``sample_context``) gives up."""
    data_policy: CableDataPolicyCfg = CableDataPolicyCfg()
    """How the data episodes start (``collect_episode``)."""

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt / self.timestep))

    @property
    def max_step(self) -> float:
        """Largest displacement of the driven end per axis in one env step (m)."""
        return self.max_speed * self.control_dt


@dataclass(frozen=True, eq=False)
class CableTask(Task):
    """A cable test case. ``start`` and ``goal`` are full true states (``state_names``);
    ``context`` and ``context_image`` are the posts and the scene without the cable for
    CableParam, None for Cable."""

    start_sim_state: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    """MuJoCo integration state (``mj_getState``) of the start."""
    goal_sim_state: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    """MuJoCo integration state of the goal (renders to ``goal_image`` exactly)."""
    start_config: str = ""
    """The predefined configuration the start was perturbed from."""
    goal_config: str = ""
    start_nodes: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    """(N+1, 2) cable polyline of the start, anchor first, driven end last."""
    goal_nodes: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    """(N+1, 2) cable polyline of the goal."""
    reference_steps: int = 0
    """Steps the retrace controller (``CableEnv.rollout``) took to solve the case."""


@dataclass(frozen=True)
class RolloutResult(_RolloutResult):
    """Outcome of one reference-controller episode; ``final_distance`` is the mean
    segment-centre distance from the goal at the end (m)."""

    ends: np.ndarray  # (steps + 1, 2) float32 driven-end positions
    actions: np.ndarray  # (steps, 2) float32: replayed through ``step`` they do the same


@dataclass(frozen=True)
class PhysicsCheckResult:
    """Worst values over every substep of ``CableEnv.physics_check`` (metres)."""

    steps: int
    substeps: int
    penetration: float
    """Deepest any cable capsule reaches into a post (negative: never touched)."""
    end_penetration: float
    """Deepest the driven end's disc reaches into a post."""
    attachment_error: float
    """Largest distance between the driven body and the cable's first joint."""
    anchor_error: float
    """Largest distance of the cable's fixed end from the anchor."""
    out_of_plane: float
    """Largest |z| of a segment."""
    outside: float
    """Furthest any part of the cable reaches beyond the image edge (negative: inside)."""
    seconds: float


def _segment_point_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from points (K, 2) to segments a->b (M, 2): (M, K)."""
    ab = b - a
    t = ((points[None] - a[:, None]) * ab[:, None]).sum(-1) / np.maximum(
        (ab ** 2).sum(-1)[:, None], 1e-18)
    q = a[:, None] + np.clip(t, 0.0, 1.0)[..., None] * ab[:, None]
    return np.linalg.norm(points[None] - q, axis=-1)


def homotopy_word(polyline: np.ndarray, posts: np.ndarray) -> tuple[int, ...]:
    """How a planar path winds among the posts: the sequence of its crossings of the upward
    vertical ray from each post (+k+1 crossing post k's ray left to right, -k-1 right to
    left), with adjacent inverse pairs cancelled. Two paths with the same ends are homotopic
    (one can be moved into the other without passing a post) exactly when their words are
    equal. polyline (M, 2), posts (K, 2)."""
    pts = np.asarray(polyline, np.float64).reshape(-1, 2)
    posts = np.asarray(posts, np.float64).reshape(-1, 2)
    word: list[int] = []
    for a, b in zip(pts[:-1], pts[1:]):
        hits = []
        for k, (px, py) in enumerate(posts):
            if (a[0] - px) * (b[0] - px) < 0:
                t = (px - a[0]) / (b[0] - a[0])
                if a[1] + t * (b[1] - a[1]) > py:
                    hits.append((t, k + 1 if a[0] < px else -(k + 1)))
        for _, letter in sorted(hits):
            if word and word[-1] == -letter:
                word.pop()
            else:
                word.append(letter)
    return tuple(word)


def lay_curve(points: np.ndarray, length: float, segments: int) -> np.ndarray:
    """Nodes (segments + 1, 2) of a cable laid from ``points[0]`` along a smooth curve
    through ``points`` (M, 2): a centripetal Catmull-Rom spline, walked in equal chords of
    ``length / segments``, continued straight past the last point if it is too short."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    ctrl = np.vstack([2 * p[0] - p[1], p, 2 * p[-1] - p[-2]])
    dense = [p[:1]]
    for i in range(1, len(ctrl) - 2):
        p0, p1, p2, p3 = ctrl[i - 1:i + 3]
        t0 = 0.0
        t1 = t0 + np.linalg.norm(p1 - p0) ** 0.5
        t2 = t1 + np.linalg.norm(p2 - p1) ** 0.5
        t3 = t2 + np.linalg.norm(p3 - p2) ** 0.5
        t = np.linspace(t1, t2, 41)[1:, None]
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        dense.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    curve = np.vstack(dense)
    tangent = curve[-1] - curve[-2]
    curve = np.vstack([curve, curve[-1] + tangent / np.linalg.norm(tangent) * length])
    seg = length / segments
    nodes, i = [curve[0]], 0
    while len(nodes) <= segments:
        c = nodes[-1]
        while np.linalg.norm(curve[i + 1] - c) < seg:  # the first dense point beyond a chord
            i += 1
        a, b = curve[i], curve[i + 1]  # |a - c| <= seg < |b - c|: the chord ends on a-b
        d, f = b - a, a - c
        qa, qb, qc = d @ d, 2 * f @ d, f @ f - seg ** 2
        s = (-qb + np.sqrt(max(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa)
        nodes.append(a + s * d)
    return np.asarray(nodes)


def _model_xml(cfg: CableCfg, posts: np.ndarray) -> str:
    """MJCF of the scene with posts (K, 2) at their initial places. The driven body is the
    cable's root: its first segment hangs on the body's ball joint; the last segment's far
    end is pinned to the anchor. The cable starts straight from the end to the anchor."""
    h, rc, L, n = cfg.half_size, cfg.cable_radius, cfg.length, cfg.segments
    ax, ay = cfg.anchor
    ex, ey = ax + L, ay
    reach = h - cfg.end_radius
    contact = f'condim="1" margin="{cfg.contact_margin}"'
    # own bodies, moved through body_pos: a world geom's place is baked into the world
    # body's collision tree, and a moved world geom is not collided where it is drawn
    posts_xml = "\n".join(
        f'<body name="post{k}" pos="{x} {y} 0"><geom name="post{k}" type="capsule" '
        f'size="{cfg.post_radius} 0.05" rgba=".18 .22 .45 1" contype="2" conaffinity="1" '
        f'{contact}/></body>'
        for k, (x, y) in enumerate(posts))
    t = 0.05
    walls = "\n".join(
        f'<geom type="box" size="{sx} {sy} 0.05" pos="{px} {py} 0" group="3" rgba="0 0 0 0" '
        f'contype="2" conaffinity="1" {contact}/>'
        for px, py, sx, sy in ((h + t, 0, t, h + 2 * t), (-h - t, 0, t, h + 2 * t),
                               (0, h + t, h + 2 * t, t), (0, -h - t, h + 2 * t, t)))
    vertex = " ".join(f"{-k * L / n:.7f} 0 0" for k in range(n + 1))
    S = cfg.image_size
    return f"""<mujoco model="cable">
  <extension><plugin plugin="mujoco.elasticity.cable"/></extension>
  <compiler autolimits="true"/>
  <option timestep="{cfg.timestep}" gravity="0 0 0" integrator="implicitfast"/>
  <visual>
    <quality offsamples="{cfg.msaa_samples}" shadowsize="0" numslices="12" numstacks="6"/>
    <global offwidth="{S}" offheight="{S}"/>
    <headlight ambient="1 1 1" diffuse="0 0 0" specular="0 0 0"/>
  </visual>
  <worldbody>
    <camera name="top" pos="0 0 1" xyaxes="1 0 0 0 1 0" orthographic="true" fovy="{2 * h}"/>
    <geom name="table" type="plane" size="{h} {h} 0.01" pos="0 0 -0.06" rgba=".93 .93 .93 1"
          contype="0" conaffinity="0"/>
    <geom name="socket" type="box" size="0.012 0.012 0.005" pos="{ax} {ay} -0.05"
          rgba=".35 .35 .35 1" contype="0" conaffinity="0"/>
    {posts_xml}
    {walls}
    <body name="end" pos="{ex} {ey} 0">
      <joint name="end_x" type="slide" axis="1 0 0" range="{-reach - ex} {reach - ex}"
             damping="0.1"/>
      <joint name="end_y" type="slide" axis="0 1 0" range="{-reach - ey} {reach - ey}"
             damping="0.1"/>
      <geom name="end" type="sphere" size="{cfg.end_radius}" mass="{cfg.end_mass}" group="1"
            rgba=".85 .1 .1 1" contype="4" conaffinity="2" {contact}/>
      <composite type="cable" vertex="{vertex}" initial="ball">
        <plugin plugin="mujoco.elasticity.cable">
          <config key="twist" value="{cfg.twist}"/>
          <config key="bend" value="{cfg.bend}"/>
          <config key="flat" value="true"/>
        </plugin>
        <joint kind="main" damping="{cfg.joint_damping}"/>
        <geom type="capsule" size="{rc}" rgba=".95 .6 .1 1" density="{cfg.density}" group="1"
              contype="1" conaffinity="{3 if cfg.self_collision else 2}" {contact}/>
      </composite>
    </body>
  </worldbody>
  <equality>
    <connect name="anchor" body1="B_last" body2="world" anchor="{L / n} 0 0" solref="0.01 1"
             solimp="0.99 0.999 0.001"/>
  </equality>
  <contact><exclude body1="B_first" body2="end"/></contact>
  <actuator>
    <velocity name="vx" joint="end_x" kv="{cfg.end_gain}"
              ctrlrange="{-cfg.max_speed} {cfg.max_speed}"
              forcerange="{-cfg.end_force} {cfg.end_force}"/>
    <velocity name="vy" joint="end_y" kv="{cfg.end_gain}"
              ctrlrange="{-cfg.max_speed} {cfg.max_speed}"
              forcerange="{-cfg.end_force} {cfg.end_force}"/>
  </actuator>
</mujoco>"""


_PLANE_HEIGHT = 1e4
"""Height of the points the in-plane tendons run to: a segment that moves 0.5 m sideways
moves 12 um out of the plane."""


def build_model(mujoco: Any, cfg: CableCfg, posts: np.ndarray) -> Any:
    """Compile the scene (``_model_xml``) and hold every segment's centre in the plane z = 0
    with a tendon-length equality to a point ``_PLANE_HEIGHT`` above it."""
    spec = mujoco.MjSpec.from_string(_model_xml(cfg, posts))
    first = spec.compile()
    data = mujoco.MjData(first)
    mujoco.mj_forward(first, data)
    names = ["B_first"] + [f"B_{k}" for k in range(1, cfg.segments - 1)] + ["B_last"]
    half = cfg.length / cfg.segments / 2
    for k, name in enumerate(names):
        spec.body(name).add_site(name=f"plane_{k}", pos=[half, 0, 0], group=5)
        c = data.xipos[first.body(name).id]
        spec.worldbody.add_site(name=f"above_{k}", pos=[c[0], c[1], _PLANE_HEIGHT], group=5)
        tendon = spec.add_tendon(name=f"plane_{k}")
        tendon.wrap_site(f"plane_{k}")
        tendon.wrap_site(f"above_{k}")
        eq = spec.add_equality(name=f"plane_{k}", type=mujoco.mjtEq.mjEQ_TENDON,
                               name1=f"plane_{k}")
        eq.data[:5] = 0.0  # polycoef: keep the length it has at qpos0
    if cfg.draw_radius is not None and not cfg.draw_radius > 0:
        raise ValueError(f"draw_radius must be positive (or None: cable_radius), got "
                         f"{cfg.draw_radius!r}")
    if cfg.draw_radius not in (None, cfg.cable_radius) or cfg.draw_gradient:
        _add_drawn_cable(mujoco, spec, first, cfg, names)
    model = spec.compile()
    model.stat.extent = 4 * cfg.half_size  # the far points would set the camera clip planes
    model.stat.center[:] = 0.0
    return model


_RAMP = (np.array([0.95, 0.6, 0.1]), np.array([0.1, 0.7, 0.25]))
"""Colours of the drawn cable's ramp: at the anchor (the cable's one colour without
``draw_gradient``, as ``_model_xml`` draws it), at the driven end."""


def _add_drawn_cable(mujoco: Any, spec: Any, first: Any, cfg: CableCfg,
                     names: list[str]) -> None:
    """Draw the cable with geoms of its own (``draw_radius``, ``draw_gradient``): one capsule
    per segment where the contact capsule lies, massless and without contacts; the contact
    capsules are made invisible. ``names`` runs from the driven end to the anchor."""
    n = len(names)
    radius = cfg.cable_radius if cfg.draw_radius is None else cfg.draw_radius
    for k, name in enumerate(names):
        g = first.body_geomadr[first.body(name).id]
        spec.body(name).geoms[0].rgba = [0.0, 0.0, 0.0, 0.0]
        t = (n - 1 - k) / (n - 1) if cfg.draw_gradient else 0.0  # 0 anchor, 1 driven end
        rgb = _RAMP[0] + t * (_RAMP[1] - _RAMP[0])
        spec.body(name).add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[radius, first.geom_size[g, 1], 0],
            pos=first.geom_pos[g], quat=first.geom_quat[g], rgba=[*rgb, 1.0], group=1,
            contype=0, conaffinity=0, density=0.0, mass=0.0)


class CableEnv(ImageEnvMixin, gym.Env[np.ndarray, np.ndarray]):
    """Cable: the cable among 4 fixed posts at (-0.08, +-0.06) and (0.04, +-0.06).

    ``reset(seed=..., options=...)`` options: ``{"task": CableTask}`` starts that task;
    ``{"config": name, "context": posts (CableParam)}`` starts at a predefined
    configuration, with no goal; no options: a test case drawn from ``np_random``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}
    name: ClassVar[str] = "Cable"
    difficulties: ClassVar[tuple[str, ...]] = ("hard",)
    default_difficulty: ClassVar[str] = "hard"
    N_POSTS: ClassVar[int] = 4
    FIXED_POSTS: ClassVar[tuple[Point, ...]] = ((-0.08, 0.06), (-0.08, -0.06),
                                                (0.04, 0.06), (0.04, -0.06))
    MIN_END_DISTANCE: ClassVar[float] = 0.0
    """Smallest distance between the start's and the goal's driven end in a test case."""
    MIN_CASE_DISTANCE: ClassVar[float] = 0.03
    """Smallest mean segment distance between a test case's start and goal (2 x goal_tol)."""
    REQUIRE_REWINDING: ClassVar[bool] = False
    """Keep only test cases in which moving the end straight to the goal's end leaves the
    cable wound round the posts otherwise than the goal's (``homotopy_word``)."""
    LAY_CLEARANCE: ClassVar[float] = 0.005
    """A configuration is used in a layout only if its laid cable keeps this far from every
    post (beyond the two radii) and its end this far inside the end's range."""
    context_names: ClassVar[tuple[str, ...]] = ()
    TRIES_PER_LAYOUT: ClassVar[int] = 30
    """CableParam with no context given: draws in one layout before a new one is drawn."""
    _cache_size: ClassVar[int] = 8

    def __init__(self, render_mode: str | None = None, cfg: CableCfg | None = None,
                 **overrides: Any):
        self._configure(cfg or CableCfg(), overrides, render_mode, action_dim=2)
        cfg = self.cfg
        S = cfg.image_size
        n = cfg.segments
        self.segment_names = tuple(f"s{k:02d}_{c}" for k in range(n) for c in ("x", "y"))
        self.state_names: tuple[str, ...] = self.segment_names + self.context_names
        self._renderer = None
        mj = _import_mujoco()
        self._mj = mj
        posts = np.asarray(self._initial_posts(), np.float64).reshape(self.N_POSTS, 2)
        self.model = build_model(mj, cfg, posts)
        self.data = mj.MjData(self.model)
        m = self.model
        # composite order runs from the driven end to the anchor; ours from the anchor
        first = m.body("B_first").id
        self._bodies = np.arange(first, first + n)[::-1]
        self._geoms = m.body_geomadr[self._bodies]
        self._ball_qpos = m.jnt_qposadr[m.body_jntadr[np.arange(first, first + n)]]
        bq = m.body_quat[first:first + n]  # rotations about z only (the cable lies in z = 0)
        self._rest_turn = 2 * np.arctan2(bq[:, 3], bq[:, 0])
        self._post_bodies = np.array([m.body(f"post{k}").id for k in range(self.N_POSTS)])
        self._end_body = m.body("end").id
        self._end_home = m.body_pos[self._end_body, :2].copy()
        self._seg_len = cfg.length / n
        self._anchor = np.asarray(cfg.anchor, np.float64)
        self._state_spec = mj.mjtState.mjSTATE_INTEGRATION
        self._renderer = mj.Renderer(m, S, S)
        _LIVE.add(self)
        if not _AT_EXIT:  # after the first context: mujoco.egl registers eglTerminate then,
            atexit.register(_close_live_envs)  # and atexit runs the later handler first
            _AT_EXIT.append(True)
        for f in (mj.mjtRndFlag.mjRND_SHADOW, mj.mjtRndFlag.mjRND_REFLECTION,
                  mj.mjtRndFlag.mjRND_SKYBOX):
            self._renderer.scene.flags[f] = False
        self._vopt = mj.MjvOption()
        self._vopt.sitegroup[:] = 0
        self._vopt.flags[mj.mjtVisFlag.mjVIS_TENDON] = False
        self._vopt_scene = mj.MjvOption()  # the context image: no cable, no end
        self._vopt_scene.sitegroup[:] = 0
        self._vopt_scene.flags[mj.mjtVisFlag.mjVIS_TENDON] = False
        self._vopt_scene.geomgroup[1] = 0
        self._posts = posts.copy()
        self._layouts: OrderedDict[bytes, dict[str, Any]] = OrderedDict()
        self._goal_state = np.full(len(self.state_names), np.nan, np.float32)
        self._elapsed = 0
        self._obs: np.ndarray | None = None
        names = self.configurations()
        self.predefined(names[0])  # a valid state before the first reset

    # -- layout -------------------------------------------------------------------------
    @property
    def is_parameterised(self) -> bool:
        return bool(self.context_names)

    def _initial_posts(self) -> np.ndarray:
        return np.asarray(self.FIXED_POSTS, np.float64)

    def sample_context(self, rng: np.random.Generator) -> np.ndarray | None:
        """A random context (P,) float32; None for Cable."""
        return None

    def _posts_of(self, context: np.ndarray | None) -> np.ndarray:
        """Post centres (K, 2) float64 of a context (Cable: None, the fixed posts)."""
        if not self.is_parameterised:
            if context is not None:
                raise ValueError(f"{self.name} has no context parameters; pass context=None")
            return np.asarray(self.FIXED_POSTS, np.float64)
        if context is None:
            raise ValueError(f"{self.name} needs a context ({len(self.context_names)} floats)")
        c = np.asarray(context, np.float64).reshape(-1)
        if c.shape != (len(self.context_names),) or not np.all(np.isfinite(c)):
            raise ValueError(f"{self.name} context must be {len(self.context_names)} finite "
                             f"floats, got {context!r}")
        return c.reshape(self.N_POSTS, 2)

    @property
    def context(self) -> np.ndarray | None:
        """Current context (P,) float32, or None."""
        return self._posts.reshape(-1).astype(np.float32) if self.is_parameterised else None

    @property
    def posts(self) -> np.ndarray:
        """(K, 2) float64 post centres of the current layout."""
        return self._posts.copy()

    def _set_posts(self, posts: np.ndarray) -> None:
        posts = np.asarray(posts, np.float64).reshape(self.N_POSTS, 2)
        if not np.array_equal(posts, self._posts):
            self.model.body_pos[self._post_bodies, :2] = posts
            self._posts = posts.copy()

    def config_vias(self, posts: np.ndarray) -> dict[str, np.ndarray]:
        """Via points (M, 2) of each predefined configuration in a layout (Cable: ``CONFIGS``)."""
        return {k: np.asarray(v, np.float64) for k, v in CONFIGS.items()}

    def _layout(self, context: np.ndarray | None) -> dict[str, Any]:
        """The cached record of a layout: its posts, the laid nodes of its usable
        configurations and the settled simulator states computed so far."""
        posts = self._posts if context is None else self._posts_of(context)
        key = posts.astype(np.float32).tobytes()
        rec = self._layouts.get(key)
        if rec is None:
            nodes = {}
            for name, vias in self.config_vias(posts).items():
                n = lay_curve(np.vstack([self._anchor, vias]), self.cfg.length,
                              self.cfg.segments)
                if self._lay_ok(n, posts):
                    nodes[name] = n
            rec = {"posts": posts.copy(), "nodes": nodes, "states": {}}
            self._layouts[key] = rec
            if len(self._layouts) > self._cache_size:
                self._layouts.popitem(last=False)
        else:
            self._layouts.move_to_end(key)
        return rec

    def _lay_ok(self, nodes: np.ndarray, posts: np.ndarray) -> bool:
        cfg, c = self.cfg, self.LAY_CLEARANCE
        gap = _segment_point_distances(posts, nodes[:-1], nodes[1:]).min()
        reach = cfg.half_size - cfg.end_radius - c
        return bool(gap >= cfg.post_radius + cfg.cable_radius + c
                    and np.abs(nodes[-1]).max() <= reach
                    and np.abs(nodes).max() <= cfg.half_size - cfg.cable_radius - c
                    and np.linalg.norm(posts - nodes[-1], axis=1).min()
                    >= cfg.post_radius + cfg.end_radius + c)

    def configurations(self, context: np.ndarray | None = None) -> list[str]:
        """Names of the predefined configurations usable in a layout (None: current)."""
        return list(self._layout(context)["nodes"])

    def laid_nodes(self, name: str, context: np.ndarray | None = None) -> np.ndarray:
        """(N+1, 2) nodes of a configuration as laid, before it settles."""
        return self._layout(context)["nodes"][name].copy()

    # -- simulation ---------------------------------------------------------------------
    def get_sim_state(self) -> np.ndarray:
        """The MuJoCo integration state (qpos, qvel, act, warm start...) as a flat array."""
        mj = self._mj
        out = np.empty(mj.mj_stateSize(self.model, self._state_spec))
        mj.mj_getState(self.model, self.data, out, self._state_spec)
        return out

    def set_sim_state(self, state: np.ndarray) -> None:
        """Restore ``get_sim_state`` (the layout, i.e. the posts, is kept)."""
        mj = self._mj
        mj.mj_setState(self.model, self.data, np.asarray(state, np.float64), self._state_spec)
        mj.mj_forward(self.model, self.data)

    def step_outcomes(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The segment centres (N, 2) after one step of ``action`` from the current sim
        state, as it is and with every velocity set to zero first: how far apart they end is
        the motion no frame shows (``examples/cable_markov_probe.py``). Time, positions and
        velocities are left as they were (the solver's warm start is recomputed)."""
        s = self.get_sim_state()
        try:
            self._simulate(action)
            as_is = self.segment_centres()
            self.set_sim_state(s)
            self.data.qvel[:] = 0.0
            self._mj.mj_forward(self.model, self.data)
            self._simulate(action)
            return as_is, self.segment_centres()
        finally:
            self.set_sim_state(s)

    def _begin_step(self, action: np.ndarray) -> None:
        self.data.ctrl[:] = np.clip(action, -1.0, 1.0) * self.cfg.max_speed

    def _end_step(self) -> None:
        """Quasi-statically, the step ends with the cable and the end at rest."""
        if self.cfg.quasi_static:
            self.data.qvel[:] = 0.0
            self.data.qacc_warmstart[:] = 0.0

    def _simulate(self, action: np.ndarray) -> None:
        self._begin_step(action)
        self._mj.mj_step(self.model, self.data, nstep=self.cfg.substeps)
        self._end_step()
        # mj_step leaves the positions of its last substep's start: bring them up to qpos
        # (the state, the image and a restored sim state then agree)
        self._mj.mj_kinematics(self.model, self.data)

    def _lay(self, nodes: np.ndarray) -> None:
        """Put the cable at rest on the polyline ``nodes`` (N+1, 2), anchor first."""
        mj, d = self._mj, self.data
        mj.mj_resetData(self.model, d)
        pts = np.asarray(nodes, np.float64)[::-1]  # from the driven end, as the composite runs
        d.qpos[:2] = pts[0] - self._end_home
        heading = np.arctan2(*(pts[1:] - pts[:-1])[:, ::-1].T)
        # each joint turns its segment about z relative to its parent's frame and the
        # segment's own offset in it (the first segment points back at the anchor: pi)
        turn = np.diff(np.concatenate([[0.0], heading])) - self._rest_turn
        quat = np.column_stack([np.cos(turn / 2), np.zeros((len(turn), 2)), np.sin(turn / 2)])
        for adr, q in zip(self._ball_qpos, quat):
            d.qpos[adr:adr + 4] = q
        mj.mj_forward(self.model, d)

    def nodes(self) -> np.ndarray:
        """The cable polyline: (N+1, 2) float64, anchor end first, driven end last."""
        d = self.data
        origins = d.xpos[self._bodies, :2]  # each segment's joint, at its driven-end side
        far = d.xpos[self._bodies[0], :2] + self._seg_len * d.xmat[self._bodies[0]].reshape(
            3, 3)[:2, 0]
        return np.vstack([far, origins])

    def segment_centres(self) -> np.ndarray:
        """(N, 2) float64 centres of the segments, anchor end first."""
        return self.data.geom_xpos[self._geoms, :2].copy()

    @property
    def end_position(self) -> np.ndarray:
        """(2,) float64 position of the driven end."""
        return self.data.xpos[self._end_body, :2].copy()

    def state(self) -> np.ndarray:
        """True low-dimensional state (``state_names``): (S,) float32."""
        parts = [self.segment_centres().reshape(-1)]
        if self.is_parameterised:
            parts.append(self._posts.reshape(-1))
        return np.concatenate(parts).astype(np.float32)

    def distance(self, state: np.ndarray, goal: np.ndarray) -> float:
        """Mean distance between the segment centres of two states (m)."""
        return float(self.state_distances(state, goal))

    def state_distances(self, P: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """``distance`` for batches of true states (..., S): (...,) float64."""
        n = self.cfg.segments
        P, Q = np.asarray(P, np.float64), np.asarray(Q, np.float64)
        a = P[..., :2 * n].reshape(P.shape[:-1] + (n, 2))
        b = Q[..., :2 * n].reshape(Q.shape[:-1] + (n, 2))
        return np.linalg.norm(a - b, axis=-1).mean(-1)

    # -- images -------------------------------------------------------------------------
    def render_image(self) -> np.ndarray:
        """The current scene from the top camera: (S, S, 3) uint8."""
        self._renderer.update_scene(self.data, "top", self._vopt)
        return self._renderer.render().copy()

    def context_image(self, context: np.ndarray | None = None) -> np.ndarray:
        """The scene without the cable and its end (S, S, 3) uint8 (None: current layout)."""
        keep = self._posts.copy()
        try:
            if context is not None:
                self._set_posts(self._posts_of(context))
            self._mj.mj_kinematics(self.model, self.data)
            self._renderer.update_scene(self.data, "top", self._vopt_scene)
            return self._renderer.render().copy()
        finally:
            self._set_posts(keep)
            self._mj.mj_kinematics(self.model, self.data)

    # -- predefined configurations and test cases ---------------------------------------
    def predefined(self, name: str, context: np.ndarray | None = None) -> np.ndarray:
        """The simulator state of a predefined configuration in a layout (None: current):
        the cable laid along the configuration's curve, then ``lay_settle_steps`` still
        steps; computed once per layout. Leaves the simulation in it, in that layout."""
        rec = self._layout(context)
        if name not in rec["nodes"]:
            raise ValueError(f"configuration {name!r} is not usable in this layout; usable: "
                             f"{list(rec['nodes'])}")
        self._set_posts(rec["posts"])
        if name not in rec["states"]:
            self._lay(rec["nodes"][name])
            for _ in range(self.cfg.lay_settle_steps):
                self._simulate(np.zeros(2))
            rec["states"][name] = self.get_sim_state()
        else:
            self.set_sim_state(rec["states"][name])
        return rec["states"][name].copy()

    def _perturb(self, rng: np.random.Generator) -> None:
        for _ in range(self.cfg.random_steps):
            self._simulate(rng.uniform(-1.0, 1.0, 2))
        for _ in range(self.cfg.settle_steps):
            self._simulate(np.zeros(2))

    @staticmethod
    def _same_winding(start_nodes: np.ndarray, goal_nodes: np.ndarray,
                      posts: np.ndarray) -> bool:
        """Whether the start cable followed by the end's straight move to the goal's end
        winds round the posts as the goal cable does (``homotopy_word``)."""
        return homotopy_word(np.vstack([start_nodes, goal_nodes[-1:]]), posts) == \
            homotopy_word(goal_nodes, posts)

    def sample_task(self, rng: np.random.Generator, difficulty: str | None = None,
                    context: np.ndarray | None = None) -> CableTask:
        """A random test case (appendix B): two distinct predefined configurations of the
        layout, each followed by ``random_steps`` random actions and ``settle_steps`` still
        ones; start and goal at least ``MIN_CASE_DISTANCE`` apart (mean segment distance),
        their driven ends ``MIN_END_DISTANCE`` apart, rewound as ``REQUIRE_REWINDING`` asks,
        and solved by the retrace controller within Table 6's limit (others are redrawn;
        docs/ENVIRONMENTS.md gives how many). CableParam draws the layout with
        ``sample_context`` when ``context`` is None, and a new one when a layout yields no
        case in ``TRIES_PER_LAYOUT`` draws."""
        difficulty = difficulty or self.default_difficulty
        if difficulty not in self.difficulties:
            raise ValueError(f"{self.name} difficulty must be one of {self.difficulties}, "
                             f"got {difficulty!r}")
        if context is not None or not self.is_parameterised:
            posts = self._posts_of(context)
            task = self._sample_case(rng, difficulty, posts, self.cfg.max_tries)
            if task is None:
                raise RuntimeError(f"could not sample a {self.name} test case in "
                                   f"{self.cfg.max_tries} tries (posts {posts.tolist()})")
            return task
        for _ in range(self.cfg.max_tries):
            posts = self._posts_of(self.sample_context(rng))
            task = self._sample_case(rng, difficulty, posts, self.TRIES_PER_LAYOUT)
            if task is not None:
                return task
        raise RuntimeError(f"could not sample a {self.name} test case in {self.cfg.max_tries} "
                           f"layouts")

    def _case_pairs(self, posts: np.ndarray) -> list[tuple[str, str]]:
        """The (start, goal) configuration pairs a case may be drawn from in a layout."""
        ctx = posts.reshape(-1) if self.is_parameterised else None
        rec = self._layout(ctx)
        names = list(rec["nodes"])
        return [(a, b) for a in names for b in names if a != b and not (
            self.REQUIRE_REWINDING and self._same_winding(rec["nodes"][a], rec["nodes"][b],
                                                          posts))]

    def _sample_case(self, rng: np.random.Generator, difficulty: str, posts: np.ndarray,
                     tries: int) -> CableTask | None:
        """``sample_task`` in one layout: a case, or None after ``tries`` draws."""
        ctx = posts.reshape(-1).astype(np.float32) if self.is_parameterised else None
        pairs = self._case_pairs(posts)
        if not pairs:
            return None
        for _ in range(tries):
            a, b = pairs[int(rng.integers(len(pairs)))]
            self.predefined(a, ctx)
            self._perturb(rng)
            start, start_sim, start_nodes = self.state(), self.get_sim_state(), self.nodes()
            self.predefined(b, ctx)
            self._perturb(rng)
            goal, goal_sim, goal_nodes = self.state(), self.get_sim_state(), self.nodes()
            if (self.distance(start, goal) < self.MIN_CASE_DISTANCE
                    or np.linalg.norm(start_nodes[-1] - goal_nodes[-1]) < self.MIN_END_DISTANCE
                    or (self.REQUIRE_REWINDING
                        and self._same_winding(start_nodes, goal_nodes, posts))):
                continue
            task = CableTask(start=start, goal=goal, goal_image=self.render_image(), context=ctx,
                             context_image=None if ctx is None else self.context_image(ctx),
                             difficulty=difficulty, start_sim_state=start_sim,
                             goal_sim_state=goal_sim, start_config=a, goal_config=b,
                             start_nodes=start_nodes, goal_nodes=goal_nodes)
            ref = self.rollout(task, "retrace", limit=self.default_max_steps)
            if not ref.success:  # loops, or the other buckling branch; redrawn
                continue
            return dataclasses.replace(task, reference_steps=ref.steps)
        return None

    # -- gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "task" in options:
            task: CableTask = options["task"]
            self._set_posts(self._posts_of(task.context))
            self.set_sim_state(task.start_sim_state)
            goal = task.goal
        elif "config" in options:
            ctx = options.get("context")
            self.predefined(options["config"], ctx if ctx is not None else self.context)
            goal = None
        else:
            task = self.sample_task(self.np_random)
            self._set_posts(self._posts_of(task.context))
            self.set_sim_state(task.start_sim_state)
            goal = task.goal
        return self._start_episode(goal)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = self._check_action(action, 2)
        self._simulate(a)
        info, terminated, truncated = self._advance()
        reward = 0.0 if np.isnan(info["distance"]) else -info["distance"]
        return self._obs.copy(), reward, terminated, truncated, info

    def close(self) -> None:
        self._close_renderer()

    def _info(self) -> dict[str, Any]:
        s = self.state()
        dist = (float("nan") if np.isnan(self._goal_state).any()
                else self.distance(s, self._goal_state))
        return {"state": s, "success": bool(dist <= self.cfg.goal_tol), "distance": dist,
                "goal": self._goal_state.copy()}

    # -- reference controllers (true state; tests and baselines, never used by ELAST) ------
    def straight_line_action(self, goal_end: np.ndarray) -> np.ndarray:
        """Proportional control of the driven end straight towards ``goal_end`` (2,),
        saturating at a max step per axis: (2,) float32."""
        d = (np.asarray(goal_end, np.float64) - self.end_position) / self.cfg.max_step
        return np.clip(d, -1.0, 1.0).astype(np.float32)

    @staticmethod
    def retrace_path(start_nodes: np.ndarray, goal_nodes: np.ndarray,
                     diverge: float = 0.03) -> np.ndarray:
        """The retrace controller's path for the driven end: back along the start cable to
        the first node (from the anchor) where start and goal are more than ``diverge``
        apart, then out along the goal cable to its end. The cable's way round the posts is
        set by the end's path, so the cable then lies round them as the goal's does:
        (k, 2) float64."""
        s = np.asarray(start_nodes, np.float64)
        g = np.asarray(goal_nodes, np.float64)
        n = len(s) - 1
        far = np.flatnonzero(np.linalg.norm(s - g, axis=1) > diverge)
        k = max(int(far[0]) if far.size else n, 2)  # not into the anchor
        back = s[n - 1:k - 1:-1] if k < n else np.zeros((0, 2))
        return np.vstack([back, g[k:]])

    def rollout(self, task: CableTask, controller: str = "retrace", lookahead: float = 2.0,
                limit: int | None = None) -> RolloutResult:
        """Run ``controller`` on ``task`` until success or ``limit`` steps (None:
        ``max_steps``). "retrace" drives the end along ``retrace_path``, aiming at the first
        node more than ``lookahead`` max steps away (or the next one after 3 steps without
        progress), and holds it at the goal's end; "straight" drives the end straight to the
        goal's end position. Simulates without rendering (the controllers read the true
        state)."""
        if controller not in ("retrace", "straight"):
            raise ValueError(f"controller must be 'retrace' or 'straight', got {controller!r}")
        self.reset(options={"task": task})
        path = (self.retrace_path(task.start_nodes, task.goal_nodes) if controller == "retrace"
                else np.asarray(task.goal_nodes[-1:], np.float64))
        states, ends, actions = [self.state()], [self.end_position], []
        k, stall = 0, 0
        limit = self.max_steps if limit is None else limit
        success = self._info()["success"]
        while not success and len(states) <= limit:
            a, k, stall = self._follow_path(path, k, stall, lookahead)
            actions.append(a)
            states.append(self.state())
            ends.append(self.end_position)
            success = self.distance(states[-1], task.goal) <= self.cfg.goal_tol
        return RolloutResult(success=bool(success), steps=len(states) - 1,
                             final_distance=self.distance(states[-1], task.goal),
                             states=np.stack(states), ends=np.stack(ends).astype(np.float32),
                             actions=np.asarray(actions, np.float32).reshape(-1, 2))

    def _follow_path(self, path: np.ndarray, k: int, stall: int, lookahead: float = 2.0
                     ) -> tuple[np.ndarray, int, int]:
        """One step of the driven end along ``path`` (k, 2): aim at the first node from
        ``k`` on more than ``lookahead`` max steps away (or the next one after 3 steps
        without progress) and simulate; (action, new k, new stall count)."""
        e = self.end_position
        while k < len(path) - 1 and (
                np.linalg.norm(path[k] - e) < lookahead * self.cfg.max_step or stall >= 3):
            k, stall = k + 1, 0
        a = np.clip((path[k] - e) / self.cfg.max_step, -1.0, 1.0).astype(np.float32)
        self._simulate(a)
        stall = stall + 1 if np.linalg.norm(self.end_position - e) < 2e-3 else 0
        return a, k, stall

    # -- data -------------------------------------------------------------------------------
    def collect_episode(self, rng: np.random.Generator, horizon: int,
                        context: np.ndarray | None = None, hold: tuple[int, int] = (1, 6)
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One data episode: from a predefined configuration of the layout drawn uniformly
        (a ``CableDataPolicyCfg.lead_in_share`` of them after an unrecorded lead-in towards
        another one),
        uniform random actions, each held for a uniform number of steps in ``hold`` (as the
        block datasets). obs (T+1, S, S, 3) uint8, actions (T, 2) float32, states (T+1,
        len(state_names)) float32; everything random comes from ``rng``."""
        if self.is_parameterised and context is None:
            raise ValueError(f"{self.name} needs the episode's context")
        names = self.configurations(context)
        first = names[int(rng.integers(len(names)))]
        self.reset(options={"config": first, "context": context})
        p = self.cfg.data_policy
        # no draws without a lead-in: the random stream of the datasets from before it
        if p.lead_in_max > 0 and rng.random() < p.lead_in_share:
            others = [n for n in names if n != first]
            if others:  # a layout of one usable configuration has nowhere to lead to
                target = self.laid_nodes(others[int(rng.integers(len(others)))], context)
                path, k, stall = self.retrace_path(self.nodes(), target), 0, 0
                for _ in range(int(rng.integers(0, p.lead_in_max + 1))):
                    _, k, stall = self._follow_path(path, k, stall)
                self._obs = self.render_image()
        S = self.cfg.image_size
        obs = np.empty((horizon + 1, S, S, 3), np.uint8)
        actions = np.empty((horizon, 2), np.float32)
        states = np.empty((horizon + 1, len(self.state_names)), np.float32)
        obs[0], states[0] = self._obs, self.state()
        t = 0
        while t < horizon:
            a = rng.uniform(-1.0, 1.0, 2).astype(np.float32)
            for _ in range(min(int(rng.integers(hold[0], hold[1] + 1)), horizon - t)):
                self._simulate(a)
                actions[t] = a
                obs[t + 1], states[t + 1] = self.render_image(), self.state()
                t += 1
        return obs, actions, states

    # -- physics measurement -----------------------------------------------------------------
    def measure(self) -> np.ndarray:
        """Current (penetration, end penetration, attachment error, anchor error,
        out-of-plane, outside) in metres, as ``PhysicsCheckResult`` names them: (6,)."""
        cfg, d = self.cfg, self.data
        nodes = self.nodes()
        gap = _segment_point_distances(self._posts, nodes[:-1], nodes[1:]).min()
        end = self.end_position
        end_gap = np.linalg.norm(self._posts - end, axis=1).min()
        joint = d.xpos[self._bodies[-1], :2]  # the driven end's segment joint
        z = np.abs(d.xpos[self._bodies, 2]).max()
        outside = np.abs(nodes).max() + cfg.cable_radius - cfg.half_size
        return np.array([cfg.post_radius + cfg.cable_radius - gap,
                         cfg.post_radius + cfg.end_radius - end_gap,
                         np.linalg.norm(joint - end), np.linalg.norm(nodes[0] - self._anchor),
                         z, outside])

    def physics_check(self, steps: int = 2000, seed: int = 0, episode: int = 50,
                      layout_every: int = 4, hold: tuple[int, int] = (1, 6)
                      ) -> PhysicsCheckResult:
        """Drive the end with held uniform random actions (as the datasets do) for ``steps``
        steps, from a random predefined configuration every ``episode`` steps (CableParam:
        in a new random layout every ``layout_every`` episodes), and return the worst
        ``measure`` over every substep."""
        mj = self._mj
        rng = np.random.default_rng(seed)
        worst = np.full(6, -np.inf)
        t0 = time.perf_counter()
        a, left, ctx = np.zeros(2), 0, self.context
        for k in range(steps):
            if k % episode == 0:
                if self.is_parameterised and k % (episode * layout_every) == 0:
                    ctx = self.sample_context(rng)
                names = self.configurations(ctx)
                self.predefined(names[int(rng.integers(len(names)))], ctx)
                left = 0
            if left == 0:
                a, left = rng.uniform(-1.0, 1.0, 2), int(rng.integers(hold[0], hold[1] + 1))
            left -= 1
            self._begin_step(a)
            for _ in range(self.cfg.substeps):
                mj.mj_step(self.model, self.data)
                worst = np.maximum(worst, self.measure())
            self._end_step()
        return PhysicsCheckResult(steps, steps * self.cfg.substeps, *map(float, worst),
                                  seconds=time.perf_counter() - t0)


class CableParamEnv(CableEnv):
    """CableParam: the cable among 2 posts at random x-y positions (the context, (x0, y0,
    x1, y1)): x uniform in [-0.10, 0.0] each, post 0 above the anchor's line (y in
    [0.055, 0.10]), post 1 below it (y in [-0.10, -0.055]); a layout is kept if at least
    ``MIN_CONFIGS`` configurations fit it and one pair of them needs rewinding. The
    configurations pass between, over or under both posts and end up-right, right or
    down-right. Test cases: driven ends at least 75 mm apart (appendix B), and the end's
    straight move to the goal's would leave the cable wound otherwise than the goal's. The
    context image is the scene without the cable."""

    name = "CableParam"
    N_POSTS = 2
    MIN_END_DISTANCE = 0.075
    REQUIRE_REWINDING = True
    MIN_CONFIGS = 4
    X_RANGE = (-0.10, 0.0)
    """Between the anchor and the centre, so that configurations passing a post on
    different sides differ along most of the cable. (x up to 0.09 gave the same straight-line
    rates, 17 % of 30 cases without the rewinding filter and 0 % with it.)"""
    Y_RANGE = (0.055, 0.10)
    context_names = ("post0_x", "post0_y", "post1_x", "post1_y")

    def _initial_posts(self) -> np.ndarray:
        return np.asarray(self.FIXED_POSTS[:2], np.float64)

    def config_vias(self, posts: np.ndarray) -> dict[str, np.ndarray]:
        (xa, ya), (xb, yb) = np.asarray(posts, np.float64).reshape(2, 2)
        c = self.cfg.post_radius + self.cfg.cable_radius + 0.02
        between = ((xa + xb) / 2, (ya + yb) / 2)
        over = (xa, ya + c)
        under = (xb, yb - c)
        ends = {"up": (0.13, 0.12), "right": (0.18, 0.0), "down": (0.13, -0.12)}
        out = {}
        for side, via in (("between", between), ("over", over), ("under", under)):
            for tag, end in ends.items():
                out[f"{side}_{tag}"] = np.array([via, end])
        return out

    def sample_context(self, rng: np.random.Generator) -> np.ndarray:
        for _ in range(self.cfg.max_tries):
            xy = np.column_stack([rng.uniform(*self.X_RANGE, 2),
                                  np.array([1.0, -1.0]) * rng.uniform(*self.Y_RANGE, 2)])
            ctx = xy.reshape(-1).astype(np.float32)
            if len(self.configurations(ctx)) >= self.MIN_CONFIGS and self._case_pairs(
                    self._posts_of(ctx)):
                return ctx
        raise RuntimeError(f"could not sample a CableParam layout in {self.cfg.max_tries} tries")


ENVS: dict[str, type[CableEnv]] = {"Cable": CableEnv, "CableParam": CableParamEnv}
