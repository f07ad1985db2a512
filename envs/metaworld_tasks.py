"""Button, Drawer and Hammer: three sparse-reward Metaworld v3 tasks (MuJoCo) of the ELAST
appendix B, observed as 64x64 RGB images from an own offscreen renderer.

=============  ===============================  =================================================
short name     Metaworld v3 task                success (Metaworld's own ``evaluate_state``)
=============  ===============================  =================================================
``Button``     button-press-topdown             button pressed to within 2.4 cm of its bottom
``Drawer``     drawer-close                     handle within 5.5 cm of the closed position
``Hammer``     hammer                           nail driven in by more than 9 cm
=============  ===============================  =================================================

All three share one design (docs/ENVIRONMENTS.md gives the reasons and the measurements):

- the Metaworld env is built directly (no ``gym.make``, no Metaworld benchmark object): its
  start is chosen by setting ``hand_init_pos`` and the frozen object placement
  (``_last_rand_vec`` with ``_freeze_rand_vec``) before its own ``reset``;
- action: Metaworld's 4-d ``Box(-1, 1)``: hand (mocap) displacement of ``a[:3]`` cm per step,
  ``a[3]`` the gripper effort (+1 closes); actions are clipped to the box;
- observation: ``mujoco.Renderer`` at 64x64 from a fixed free camera per task, shadows,
  reflections and skybox off, every site hidden (so no goal markers), 4x multisampling;
- ``info["state"]``: hand position, gripper opening and the object coordinates
  (``state_names``); ``info["success"]``: Metaworld's ``evaluate_state``; success terminates,
  the appendix Table 6 limit (75 steps) truncates; reward ``float(success)``;
- a test case draws the hand start from the task's box and the objects from Metaworld's own
  range, runs the bundled scripted policy (``metaworld.policies``; Hammer's own grasp on the
  tracking hand, ``HammerEnv.scripted_action``) from there and takes as
  goal the simulator state a few steps after it first succeeds (saved, so the goal image is
  exact); starts where the scripted policy fails within the limit are redrawn.

metaworld and mujoco are imported on first use, so ``import envs`` works without them.
"""

from __future__ import annotations

import atexit
import dataclasses
import logging
import os
import warnings
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from envs.base import ImageEnvMixin, Task

logger = logging.getLogger(__name__)

INSTALL_HINT = ("the Metaworld environments (Button, Drawer, Hammer) need metaworld 3.x and "
                "mujoco 3.3: pip install 'metaworld>=3' (it pins mujoco==3.3.0); render offscreen "
                "with MUJOCO_GL=egl (the default here) or osmesa")

Vec3 = tuple[float, float, float]
_LIVE: weakref.WeakSet[MetaworldEnv] = weakref.WeakSet()
_AT_EXIT: list[bool] = []


def _close_live_envs() -> None:
    """Free every renderer before EGL is torn down; a GL context freed after that prints
    harmless but noisy EGLError tracebacks at exit."""
    for env in list(_LIVE):
        env.close()


def _import_simulator() -> tuple[Any, Any, Any]:
    """(mujoco, metaworld.envs, metaworld.policies), or ImportError saying what to install."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco loads GL
    try:
        import metaworld.envs as mw_envs
        import metaworld.policies as mw_policies
        import mujoco
    except (ImportError, OSError) as e:  # OSError: a broken mujoco install (missing .so)
        raise ImportError(f"{INSTALL_HINT} ({type(e).__name__}: {e})") from e
    return mujoco, mw_envs, mw_policies


@dataclass(frozen=True)
class DataPolicyCfg:
    """The data-collection policy of the Metaworld tasks: segments of uniform random actions,
    each held for a few steps, alternating with segments of the scripted policy plus Gaussian
    noise. Pure random actions move the hand about 1 cm a step in a random walk and almost
    never touch an object; the scripted segments carry the hand to the object and through the
    interaction, the random ones spread the data around those paths."""

    scripted_prob: float = 0.5
    """Probability that a segment is scripted. 0: the random data Table 4 suggests, whose
    objects barely move; 1: near-expert data that covers little besides the solution path."""
    scripted_min: int = 5
    """Fewest steps of a scripted segment."""
    scripted_max: int = 20
    """Most steps of a scripted segment: long enough to finish a grasp or a push."""
    noise: float = 0.3
    """Std of the Gaussian added to each scripted action (then clipped to [-1, 1]): larger and
    scripted segments stop reaching the object; 0 and they repeat one path exactly."""
    hold_min: int = 3
    """Fewest steps a random action is held (1 cm a step: shorter holds barely travel)."""
    hold_max: int = 10
    """Most steps a random action is held."""
    warmup_max: int = 60
    """Each episode first runs the noisy scripted policy for a uniform number of steps in
    [0, warmup_max], unrecorded, so that recorded episodes start anywhere along the way from
    a test-case start to the goal (the scripted policy needs 55-75 steps; a 50-step episode
    from the start alone rarely reaches the object). 0: episodes start at test-case starts."""
    start_share: float = 0.0
    """Share of episodes recorded from the test-case-like start itself, without the warmup
    (the others draw their warmup as above). The warmup spreads the starts along the whole
    way, so the start box, where every plan begins, gets few of them: in Button's first
    tracking-hand dataset 1.7 % of the states lay in its start box (docs/MODELS.md). 0: the
    warmup alone (and the random stream of datasets collected before this setting)."""


@dataclass(frozen=True)
class MetaworldCfg:
    """Rendering, task and data-policy constants of the Metaworld tasks."""

    image_size: int = 64
    """Observation height and width in pixels."""
    max_steps: int | None = None
    """Truncation limit; None takes the environment's appendix Table 6 limit
    (``envs.STEP_LIMITS``)."""
    msaa_samples: int = 4
    """Multisampling of the offscreen buffer: 0 is about 1.5x faster to render but aliased,
    and the hand's 1 cm (about 1 px) steps then show only when they cross pixel edges."""
    track_substeps: int | None = None
    """None takes the task's ``default_track_substeps``. MuJoCo substeps after every
    Metaworld step, the hand's target held, so that the hand gets where the action sent it
    before the next image. Metaworld's mocap-driven hand lags its target (by 3.4 cm at full
    speed), so one image does not show the state: under random actions a step's hand motion
    correlates 0.14-0.32 with its own action, and neither a one-step policy nor one-step
    dynamics can be learned from images. With 40 substeps it correlates 0.99-1.0 and the
    hand moves 0.88-0.96 of the commanded a cm (docs/ENVIRONMENTS.md, "The hand's lag").
    0: Metaworld's own dynamics (Hammer then plays with Metaworld's own scripted policy,
    which grasps only with the lagging hand; with the tracking hand it has its own grasp,
    ``HammerEnv.scripted_action``)."""
    settle_steps: int = 15
    """Steps with the hand held still and the gripper open after Metaworld's reset, before an
    episode starts: Metaworld drops the hammer into the table top and it takes about 12
    steps to pop out and come to rest (the other tasks are at rest already)."""
    goal_extra_steps: int = 3
    """Scripted-policy steps taken after the first success before the goal state is saved, so
    the goal lies inside the success region rather than on its boundary."""
    max_tries: int = 50
    """Start draws per test case before ``sample_task`` gives up (the scripted policy fails
    within the step limit from a few starts; those are redrawn)."""
    data_policy: DataPolicyCfg | None = None
    """How ``collect_episode`` chooses actions; None takes the task's
    ``default_data_policy``."""


@dataclass(frozen=True, eq=False)
class MetaworldTask(Task):
    """A Metaworld test case. ``start`` and ``goal`` are full true states (``state_names``)
    rather than block positions; ``context`` and ``context_image`` are None."""

    hand_init: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    """(3,) float64 Metaworld ``hand_init_pos`` of the start."""
    objects_init: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    """(k,) float64 Metaworld object placement (its ``rand_vec``) of the start."""
    goal_sim_state: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    """MuJoCo integration state (``mj_getState``) of the goal."""
    scripted_steps: int = 0
    """Steps the scripted policy took to its first success from this start."""


@dataclass(frozen=True)
class RolloutResult:
    """Outcome of one reference-controller episode."""

    success: bool
    steps: int
    final_distance: float
    """Hand distance to the goal's hand position at the end (m)."""
    states: np.ndarray  # (steps + 1, S) float32


@dataclass(frozen=True)
class MotionResult:
    """How often the objects move in a set of episodes (``MetaworldEnv.object_motion``)."""

    episodes: int
    threshold: float
    """Metres: an object "moved" in an episode once it is this far from where it started."""
    moved: dict[str, float]
    """Per object: the fraction of episodes in which it moved."""
    transitions: dict[str, float]
    """Per object: the fraction of transitions that move it by more than 1 mm."""


class MetaworldEnv(ImageEnvMixin, gym.Env[np.ndarray, np.ndarray]):
    """Base class of the Metaworld tasks; subclasses name the Metaworld env, its policy, the
    hand start box, the camera and the object coordinates of ``info["state"]``.

    ``reset(seed=..., options=...)`` options: ``{"task": MetaworldTask}`` starts that task;
    ``{"hand": (3,), "objects": (k,)}`` places hand and objects directly (either optional:
    drawn like a test case's); no options: a test case drawn from ``np_random``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 80}
    name: ClassVar[str] = ""
    mw_env: ClassVar[str] = ""
    mw_policy: ClassVar[str] = ""
    default_track_substeps: ClassVar[int] = 40
    """``MetaworldCfg.track_substeps`` when the config leaves it None."""
    default_data_policy: ClassVar[DataPolicyCfg] = DataPolicyCfg()
    """``MetaworldCfg.data_policy`` when the config leaves it None."""
    difficulties: ClassVar[tuple[str, ...]] = ("hard",)
    default_difficulty: ClassVar[str] = "hard"
    context_names: ClassVar[tuple[str, ...]] = ()
    object_names: ClassVar[tuple[str, ...]] = ()
    hand_box: ClassVar[tuple[Vec3, Vec3]] = ((0.0, 0.4, 0.2), (0.0, 0.4, 0.2))
    """(low, high) of the hand start, metres in Metaworld's world frame."""
    camera: ClassVar[tuple[float, float, float, Vec3]] = (150.0, -35.0, 1.1, (0.0, 0.65, 0.1))
    """MuJoCo free camera: azimuth, elevation (degrees), distance (m), lookat (m)."""
    straight_grab: ClassVar[float] = 1.0
    """Gripper effort of the straight-line reference controller."""
    motion_groups: ClassVar[dict[str, tuple[int, ...]]] = {}
    """Object name -> its position coordinates in ``info["state"]`` (``object_motion``)."""

    def __init__(self, render_mode: str | None = None, cfg: MetaworldCfg | None = None,
                 **overrides: Any):
        self._configure(cfg or MetaworldCfg(), overrides, render_mode, action_dim=4)
        cfg = self.cfg
        S = cfg.image_size
        if cfg.track_substeps is None:  # resolved, so that datasets record the number
            self.cfg = cfg = dataclasses.replace(cfg, track_substeps=self.default_track_substeps)
        if cfg.data_policy is None:  # resolved, so that datasets record the policy
            self.cfg = cfg = dataclasses.replace(cfg, data_policy=self.default_data_policy)
        if int(cfg.track_substeps) != cfg.track_substeps or cfg.track_substeps < 0:
            raise ValueError(f"track_substeps must be an integer >= 0, got {cfg.track_substeps!r}")
        self.state_names: tuple[str, ...] = ("hand_x", "hand_y", "hand_z", "gripper",
                                             *self.object_names)
        self._renderer = None
        mujoco, mw_envs, mw_policies = _import_simulator()
        self._mj = mujoco
        self._mw = getattr(mw_envs, self.mw_env)()
        self._mw._set_task_called = True  # we set the start ourselves, not through a Task
        self._mw._partially_observable = True
        self._mw.max_path_length = np.iinfo(np.int32).max  # our own limit truncates
        self._policy = getattr(mw_policies, self.mw_policy)()
        m = self._mw.model
        m.vis.global_.offwidth = S  # the offscreen buffer, 640x480 in Metaworld's models
        m.vis.global_.offheight = S
        m.vis.quality.offsamples = cfg.msaa_samples
        self._renderer = mujoco.Renderer(m, S, S)
        _LIVE.add(self)
        if not _AT_EXIT:  # after the first context: mujoco.egl registers eglTerminate then,
            atexit.register(_close_live_envs)  # and atexit runs the later handler first
            _AT_EXIT.append(True)
        flags = self._renderer.scene.flags
        for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                  mujoco.mjtRndFlag.mjRND_SKYBOX):
            flags[f] = False
        self._vopt = mujoco.MjvOption()
        self._vopt.sitegroup[:] = 0  # goal markers and end-effector sites are sites
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        az, el, dist, lookat = self.camera
        self._cam.azimuth, self._cam.elevation, self._cam.distance = az, el, dist
        self._cam.lookat[:] = lookat
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._mw_obs = np.zeros(39)
        self._goal_state = np.zeros(len(self.state_names), np.float32)
        self._elapsed = 0
        self._obs: np.ndarray | None = None
        self._place(np.asarray(self.hand_box[0], np.float64), self._objects_mid())

    # -- subclass hooks -----------------------------------------------------------------
    def _objects(self) -> np.ndarray:
        """The object coordinates of ``info["state"]`` (``object_names``)."""
        return self._mw_obs[4:7]

    # -- simulation -----------------------------------------------------------------------
    @property
    def is_parameterised(self) -> bool:
        return False

    @property
    def objects_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of Metaworld's own object placement (its ``_random_reset_space``)."""
        space = self._mw._random_reset_space
        return space.low.copy(), space.high.copy()

    def _objects_mid(self) -> np.ndarray:
        lo, hi = self.objects_range
        return (lo + hi) / 2

    def sample_start(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """A start: hand (3,) uniform in ``hand_box``, objects (k,) uniform in
        ``objects_range`` (float64)."""
        lo, hi = (np.asarray(b, np.float64) for b in self.hand_box)
        hand = rng.uniform(lo, hi)
        olo, ohi = self.objects_range
        return hand, rng.uniform(olo, ohi)

    def _place(self, hand: np.ndarray, objects: np.ndarray) -> None:
        """Reset the simulation to a start (Metaworld's own reset with a frozen placement)."""
        mw = self._mw
        mw.hand_init_pos = np.asarray(hand, np.float64).reshape(3).copy()
        mw._last_rand_vec = np.asarray(objects, np.float64).reshape(-1).copy()
        mw._freeze_rand_vec = True
        obs, _ = mw.reset()
        self._mw_obs = np.asarray(obs, np.float64)
        hold = np.array([0.0, 0.0, 0.0, -1.0], np.float32)
        for _ in range(self.cfg.settle_steps):
            self._sim_step(hold)

    def _sim_step(self, action: np.ndarray) -> None:
        obs, *_ = self._mw.step(np.clip(np.asarray(action, np.float32), -1.0, 1.0))
        n = int(self.cfg.track_substeps)
        if n:  # the hand catches up with its target (the mocap and the grip held)
            self._mj.mj_step(self._mw.model, self._mw.data, n)
            # positions for the image and the state from the integrated qpos (mj_step leaves
            # them one substep behind)
            self._mj.mj_forward(self._mw.model, self._mw.data)
            obs = self._mw._get_obs()
        self._mw_obs = np.asarray(obs, np.float64)

    def get_sim_state(self) -> np.ndarray:
        """The MuJoCo integration state (qpos, qvel, mocap, warm start...) as a flat array."""
        mj = self._mj
        out = np.empty(mj.mj_stateSize(self._mw.model, self._state_spec))
        mj.mj_getState(self._mw.model, self._mw.data, out, self._state_spec)
        return out

    def set_sim_state(self, state: np.ndarray) -> None:
        """Restore ``get_sim_state`` (the placement of the current episode is kept)."""
        mj = self._mj
        mj.mj_setState(self._mw.model, self._mw.data, np.asarray(state, np.float64),
                       self._state_spec)
        mj.mj_forward(self._mw.model, self._mw.data)
        self._mw_obs = np.asarray(self._mw._get_obs(), np.float64)

    def render_image(self) -> np.ndarray:
        """The current scene from the task camera: (S, S, 3) uint8."""
        self._renderer.update_scene(self._mw.data, self._cam, self._vopt)
        return self._renderer.render().copy()

    def state(self) -> np.ndarray:
        """True low-dimensional state (``state_names``): (S,) float32."""
        return np.concatenate([self._mw_obs[:4], self._objects()]).astype(np.float32)

    def state_distances(self, P: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """Euclidean distance (m) between the positions in two batches of true states
        (N, S): the hand's and every moving object's (``motion_groups``); the gripper
        opening and the hammer's orientation are left out (other units). (N,) float64."""
        dims = [0, 1, 2] + sorted({i for g in self.motion_groups.values() for i in g})
        d = np.asarray(P, np.float64)[..., dims] - np.asarray(Q, np.float64)[..., dims]
        return np.linalg.norm(d, axis=-1)

    def is_success(self) -> bool:
        """Metaworld's own success test on the current state."""
        _, info = self._mw.evaluate_state(self._mw_obs, np.zeros(4, np.float32))
        return bool(info["success"])

    def scripted_action(self) -> np.ndarray:
        """The bundled Metaworld scripted policy's action for the current state: (4,) float32
        in [-1, 1]."""
        with warnings.catch_warnings():  # its gains saturate on purpose; it warns each time
            warnings.simplefilter("ignore")
            a = self._policy.get_action(self._mw_obs)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    # -- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "task" in options:
            task: MetaworldTask = options["task"]
            hand, objects, goal = task.hand_init, task.objects_init, task.goal
        elif "hand" in options or "objects" in options:
            hand, objects = self.sample_start(self.np_random)
            hand = options.get("hand", hand)
            objects = options.get("objects", objects)
            goal = None
        else:
            task = self.sample_task(self.np_random)
            hand, objects, goal = task.hand_init, task.objects_init, task.goal
        if not (np.all(np.isfinite(hand)) and np.all(np.isfinite(objects))):
            raise ValueError(f"hand {hand!r} and objects {objects!r} must be finite")
        self._place(hand, objects)
        return self._start_episode(goal)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = self._check_action(action, 4)
        self._sim_step(a)
        info, terminated, truncated = self._advance()
        return self._obs.copy(), float(terminated), terminated, truncated, info

    def close(self) -> None:
        self._close_renderer()
        mw, self._mw = getattr(self, "_mw", None), None
        if mw is not None:
            mw.close()

    def _info(self) -> dict[str, Any]:
        return {"state": self.state(), "success": self.is_success(),
                "goal": self._goal_state.copy()}

    # -- test cases ----------------------------------------------------------------------
    def sample_task(self, rng: np.random.Generator, difficulty: str | None = None,
                    context: np.ndarray | None = None) -> MetaworldTask:
        """A random test case: a start drawn by ``sample_start`` from which the scripted policy
        succeeds within the Table 6 limit, and the state it reaches ``goal_extra_steps`` after
        its first success as the goal. Leaves the simulation at the goal."""
        difficulty = difficulty or self.default_difficulty
        if difficulty not in self.difficulties:
            raise ValueError(f"{self.name} difficulty must be one of {self.difficulties}, "
                             f"got {difficulty!r}")
        if context is not None:
            raise ValueError(f"{self.name} has no context parameters; pass context=None")
        for _ in range(self.cfg.max_tries):
            hand, objects = self.sample_start(rng)
            self._place(hand, objects)
            start = self.state()
            steps = self._run_scripted(self.default_max_steps)
            if steps is None:
                continue
            for _ in range(self.cfg.goal_extra_steps):
                self._sim_step(self.scripted_action())
            if not self.is_success():  # an overshoot out of the success region: rare
                continue
            return MetaworldTask(start=start, goal=self.state(), goal_image=self.render_image(),
                                 context=None, context_image=None, difficulty=difficulty,
                                 hand_init=hand, objects_init=objects,
                                 goal_sim_state=self.get_sim_state(), scripted_steps=steps)
        raise RuntimeError(f"the scripted policy solved none of {self.cfg.max_tries} {self.name} "
                           f"starts within {self.default_max_steps} steps")

    def _run_scripted(self, limit: int) -> int | None:
        """Run the scripted policy until success; the steps it took, None past ``limit``."""
        for t in range(limit):
            self._sim_step(self.scripted_action())
            if self.is_success():
                return t + 1
        return None

    def straight_line_action(self, goal_hand: np.ndarray) -> np.ndarray:
        """Proportional hand controller straight towards ``goal_hand`` (3,), saturating like
        the scripted policies (gain 25: full speed beyond 4 cm), gripper ``straight_grab``:
        (4,) float32."""
        d = np.clip(25.0 * (np.asarray(goal_hand, np.float64) - self._mw_obs[:3]), -1.0, 1.0)
        return np.append(d, self.straight_grab).astype(np.float32)

    def rollout(self, task: MetaworldTask, controller: str = "scripted") -> RolloutResult:
        """Run ``controller`` ("scripted": Metaworld's policy; "straight": the hand straight to
        the goal's hand position) on ``task`` until success or the step limit. Simulates
        without rendering (the controllers read the true state): about 0.5 ms a step."""
        if controller not in ("scripted", "straight"):
            raise ValueError(f"controller must be 'scripted' or 'straight', got {controller!r}")
        self.reset(options={"task": task})
        states = [self.state()]
        success = self.is_success()
        while not success and len(states) <= self.max_steps:
            self._sim_step(self.scripted_action() if controller == "scripted"
                           else self.straight_line_action(task.goal[:3]))
            states.append(self.state())
            success = self.is_success()
        return RolloutResult(success=success, steps=len(states) - 1,
                             final_distance=float(np.linalg.norm(states[-1][:3] - task.goal[:3])),
                             states=np.stack(states))

    @classmethod
    def object_motion(cls, states: np.ndarray, threshold: float = 0.01) -> MotionResult:
        """How often each object moves in episodes of true states (N, T+1, S), e.g. a
        dataset's ``states``; needs no simulator."""
        states = np.asarray(states, np.float64)
        moved, trans = {}, {}
        for obj, idx in cls.motion_groups.items():
            x = states[..., list(idx)]
            moved[obj] = float(np.mean(np.linalg.norm(x - x[:, :1], axis=-1).max(1) > threshold))
            trans[obj] = float(np.mean(np.linalg.norm(np.diff(x, axis=1), axis=-1) > 1e-3))
        return MotionResult(episodes=int(states.shape[0]), threshold=threshold, moved=moved,
                            transitions=trans)

    # -- data ------------------------------------------------------------------------------
    def data_actions(self, rng: np.random.Generator, horizon: int) -> Iterator[np.ndarray]:
        """Generator of the data policy's actions for one episode from the current state
        (``cfg.data_policy``): yields (4,) float32 and reads the state between yields."""
        p = self.cfg.data_policy
        t = 0
        while t < horizon:
            if rng.random() < p.scripted_prob:
                k = int(rng.integers(p.scripted_min, p.scripted_max + 1))
                for _ in range(min(k, horizon - t)):
                    a = self.scripted_action() + rng.normal(0.0, p.noise, 4)
                    yield np.clip(a, -1.0, 1.0).astype(np.float32)
            else:
                k = int(rng.integers(p.hold_min, p.hold_max + 1))
                a = rng.uniform(-1.0, 1.0, 4).astype(np.float32)
                for _ in range(min(k, horizon - t)):
                    yield a
            t += k

    def collect_episode(self, rng: np.random.Generator, horizon: int
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One data episode from a test-case-like start (no goal, no termination):
        obs (T+1, S, S, 3) uint8, actions (T, 4) float32, states (T+1, len(state_names))
        float32. Everything random comes from ``rng``."""
        hand, objects = self.sample_start(rng)
        self.reset(options={"hand": hand, "objects": objects})
        p = self.cfg.data_policy
        # no draw at start_share 0: the random stream of the datasets from before the share
        at_start = p.start_share > 0 and rng.random() < p.start_share
        for _ in range(0 if at_start else int(rng.integers(0, p.warmup_max + 1))):
            self._sim_step(self.scripted_action() + rng.normal(0.0, p.noise, 4))
        o, info = self.render_image(), self._info()
        S = self.cfg.image_size
        obs = np.empty((horizon + 1, S, S, 3), np.uint8)
        actions = np.empty((horizon, 4), np.float32)
        states = np.empty((horizon + 1, len(self.state_names)), np.float32)
        obs[0], states[0] = o, info["state"]
        for t, a in enumerate(self.data_actions(rng, horizon)):
            self._sim_step(a)
            actions[t] = a
            obs[t + 1], states[t + 1] = self.render_image(), self.state()
        return obs, actions, states


class ButtonEnv(MetaworldEnv):
    """Button: press the top-down button (Metaworld ``button-press-topdown-v3``). The button
    box lies in Metaworld's range (x in [-0.1, 0.1], y in [0.8, 0.9]); the hand starts further
    from it than Metaworld's fixed (0, 0.4, 0.2) (appendix B): anywhere in x [-0.3, 0.3], near
    the robot (y in [0.40, 0.50]) and low (z in [0.05, 0.15]), below the button top (z 0.31),
    so the hand must rise over the box before it presses down."""

    name = "Button"
    mw_env = "SawyerButtonPressTopdownEnvV3"
    mw_policy = "SawyerButtonPressTopdownV3Policy"
    object_names = ("button_x", "button_y", "button_z")
    motion_groups = {"button": (4, 5, 6)}
    hand_box = ((-0.3, 0.40, 0.05), (0.3, 0.50, 0.15))
    # a larger start box and a longer way than the others: 1.7 % of the first tracking-hand
    # dataset's states lay in the start box, and the first plans' trees could not leave it
    # (docs/MODELS.md, "Button: the start box in the data")
    default_data_policy = DataPolicyCfg(start_share=0.4)
    camera = (150.0, -25.0, 1.3, (0.0, 0.65, 0.22))


class DrawerEnv(MetaworldEnv):
    """Drawer: push the open drawer shut (Metaworld ``drawer-close-v3``, as in LatCo [43]).
    The cabinet lies in Metaworld's range (x in [-0.1, 0.1], y = 0.9), the drawer fully open
    (Metaworld's reset); the hand starts above and behind the handle, over the open drawer
    (x in [-0.15, 0.15], y in [0.62, 0.75], z in [0.35, 0.45]), so it must come round in front
    of the handle before it can push."""

    name = "Drawer"
    mw_env = "SawyerDrawerCloseEnvV3"
    mw_policy = "SawyerDrawerCloseV3Policy"
    object_names = ("handle_x", "handle_y", "handle_z")
    motion_groups = {"drawer": (4, 5, 6)}
    hand_box = ((-0.15, 0.62, 0.35), (0.15, 0.75, 0.45))
    camera = (150.0, -25.0, 1.3, (0.0, 0.65, 0.25))


class HammerEnv(MetaworldEnv):
    """Hammer: pick up the hammer and drive the nail into the box (Metaworld ``hammer-v3``).
    The hammer lies in Metaworld's range (x in [-0.1, 0.1], y in [0.4, 0.5]); the hand starts
    above it (x in [-0.15, 0.15], y in [0.40, 0.45], z in [0.15, 0.25]).
    ``info["state"]`` adds the hammer position and orientation (w, x, y, z) and how far the
    nail is in (its slide joint, success above 0.09)."""

    name = "Hammer"
    mw_env = "SawyerHammerEnvV3"
    mw_policy = "SawyerHammerV3Policy"
    object_names = ("hammer_x", "hammer_y", "hammer_z", "hammer_qw", "hammer_qx",
                    "hammer_qy", "hammer_qz", "nail")
    motion_groups = {"hammer": (4, 5, 6), "nail": (11,)}
    hand_box = ((-0.15, 0.40, 0.15), (0.15, 0.45, 0.25))
    camera = (150.0, -30.0, 1.05, (0.05, 0.62, 0.12))
    straight_grab = 1.0
    grasp_offset: ClassVar[tuple[float, float, float]] = (-0.04, 0.0, 0.02)
    """Where the hand closes on the handle, from the hammer's position (m): Metaworld's
    policy's point on the handle (-0.04, 0, -0.01), raised 3 cm to where the open fingers
    stop against it."""
    strike_pos: ClassVar[tuple[float, float, float]] = (0.05, 0.71, 0.16)
    """Hand position with the hammer's head on the nail (Metaworld's policy's goal)."""

    def _objects(self) -> np.ndarray:
        nail = float(self._mw.data.joint("NailSlideJoint").qpos[0])
        return np.append(self._mw_obs[4:11], nail)

    def scripted_action(self) -> np.ndarray:
        """The scripted grasp and strike of the tracking hand (``track_substeps`` > 0);
        Metaworld's bundled policy for its own lagging hand (0).

        Metaworld's policy starts closing the gripper while the hand is still 10 cm above
        the handle, which works only because its hand lags: a tracking hand gets there with
        the fingers already shut on the handle's top and never grasps. This
        one opens the gripper over the handle, descends, closes there, and once the hammer is
        held (gripper closed, the hammer at the hand or lifted off the table) carries it to
        the nail's height and plane and drives it: every one of 50 raw starts within the
        75-step limit (docs/ENVIRONMENTS.md, "Hammer's grasp", the test-case table)."""
        if not self.cfg.track_substeps:
            return super().scripted_action()
        o = self._mw_obs
        hand, opening, hammer = o[:3], o[3], o[4:7]
        grasp = hammer + np.asarray(self.grasp_offset)
        strike = np.asarray(self.strike_pos)
        held = opening < 0.6 and (np.linalg.norm(hand - grasp) < 0.05 or hammer[2] > 0.04)
        if held:  # to the nail's x-z plane first, then along y onto the nail
            far = np.linalg.norm(hand[[0, 2]] - strike[[0, 2]]) > 0.02
            target, grip = (np.array([strike[0], hand[1], strike[2]]) if far else strike), 1.0
        elif np.linalg.norm(hand[:2] - grasp[:2]) > 0.015:  # over the handle, open
            target, grip = grasp + np.array([0.0, 0.0, 0.08]), -1.0
        else:  # down onto the handle, open; close once there
            target, grip = grasp, (-1.0 if hand[2] - grasp[2] > 0.01 else 1.0)
        return np.append(np.clip(25.0 * (target - hand), -1.0, 1.0), grip).astype(np.float32)


ENVS: dict[str, type[MetaworldEnv]] = {"Button": ButtonEnv, "Drawer": DrawerEnv,
                                       "Hammer": HammerEnv}
