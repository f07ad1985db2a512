"""Shared plumbing of the image-observation environments (``PlanarSceneEnv``, ``CableEnv``,
``MetaworldEnv``): the test case (``Task``), the step limit, configuration and spaces,
action checking, ``render``, ``render_sim_state`` and ``__del__``."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

#: env settings added after datasets were first recorded, with the value data recorded
#: before them was collected with (a recorded ``env_cfg`` without the key ran with it)
LEGACY_CFG_DEFAULTS: dict[str, Any] = {"track_substeps": 0, "data_policy.start_share": 0.0,
                                       "data_policy.lead_in_max": 0, "draw_radius": None,
                                       "draw_gradient": False, "quasi_static": False}
"""Values that settings added later had before they existed, by dotted name (a nested
config's field as ``"data_policy.start_share"``): records from before the setting lack it.
One namespace for every environment (``data_policy.start_share`` is Metaworld's,
``data_policy.lead_in_max`` the cable tasks'): a new field must not take another
environment's name."""


def settings_differ(recorded: dict, now: dict, ignore: tuple[str, ...] = (),
                    _prefix: str = "") -> list[str]:
    """The settings of ``now`` (an env config as a JSON dict) that a ``recorded`` one does
    not share, by dotted name (nested configs compared field by field): a key the record
    lacks takes its ``LEGACY_CFG_DEFAULTS`` value (or is not compared when it has none);
    keys only in the record (settings since removed) are not compared."""
    out = []
    for k, v in now.items():
        name = _prefix + k
        if name in ignore:
            continue
        if k in recorded:
            if isinstance(v, dict) and isinstance(recorded[k], dict):
                out += settings_differ(recorded[k], v, ignore, name + ".")
            elif recorded[k] != v:
                out.append(name)
        elif isinstance(v, dict):  # a nested config added later: its fields' legacy values
            out += settings_differ({}, v, ignore, name + ".")
        elif name in LEGACY_CFG_DEFAULTS and LEGACY_CFG_DEFAULTS[name] != v:
            out.append(name)
    return sorted(out)


def setting_value(cfg: dict, name: str) -> Any:
    """The value of dotted setting ``name`` in config dict ``cfg``, its
    ``LEGACY_CFG_DEFAULTS`` value where the config predates it (None if neither)."""
    v: Any = cfg
    for part in name.split("."):
        if not isinstance(v, dict) or part not in v:
            return LEGACY_CFG_DEFAULTS.get(name)
        v = v[part]
    return v


@dataclass(frozen=True, eq=False)
class Task:
    """One test case: where the system starts, where it should go, and the scene. The
    planar scenes' ``start`` and ``goal`` are positions (the two controlled coordinates);
    ``CableTask`` and ``MetaworldTask`` add fields and hold full true states there."""

    start: np.ndarray
    """(2,) float32 start position."""
    goal: np.ndarray
    """(2,) float32 goal position."""
    goal_image: np.ndarray
    """(64, 64, 3) uint8: the scene with the system at the goal."""
    context: np.ndarray | None
    """(P,) float32 context parameters, None for unparameterised envs."""
    context_image: np.ndarray | None
    """(64, 64, 3) uint8 scene without the moving parts, None for unparameterised envs."""
    difficulty: str


class TableStepLimit:
    """The ``default_max_steps`` of an environment class: the ``envs.STEP_LIMITS`` entry
    (appendix Table 6) of the first class in its MRO whose own ``name`` has one, so a
    user's subclass under a new name (``class Foo(BlockSEnv): name = "Foo"``) inherits
    BlockS's limit. The table in envs/__init__.py is the one place the limits are written:
    gymnasium's registration and every class read it. A class with no such entry anywhere
    in its MRO assigns ``default_max_steps`` itself."""

    def __get__(self, obj: Any, cls: type) -> int:
        import envs  # loaded already: an environment class is imported through the package
        for klass in cls.__mro__:
            name = vars(klass).get("name")
            if isinstance(name, str) and name in envs.STEP_LIMITS:
                return envs.STEP_LIMITS[name]
        raise AttributeError(f"{cls.__name__}: no step limit for {getattr(cls, 'name', '')!r}"
                             " or its bases' names in envs.STEP_LIMITS; set default_max_steps")


class ImageEnvMixin:
    """Mixed in before ``gym.Env``; the env keeps its last observation in ``self._obs``."""

    metadata: dict[str, Any]
    state_names: tuple[str, ...]
    default_max_steps = TableStepLimit()
    """Steps before an episode is truncated when the config's ``max_steps`` is None."""

    def _configure(self, cfg: Any, overrides: dict[str, Any], render_mode: str | None,
                   action_dim: int) -> None:
        """Apply ``overrides`` to ``cfg`` (a config dataclass), fill ``max_steps`` with
        ``default_max_steps`` when None, check ``render_mode`` and set ``cfg``,
        ``render_mode``, ``max_steps`` and the (S, S, 3) uint8 image / [-1, 1]^action_dim
        spaces."""
        cfg = dataclasses.replace(cfg, **overrides)
        if cfg.max_steps is None:
            cfg = dataclasses.replace(cfg, max_steps=self.default_max_steps)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} not in {self.metadata['render_modes']}")
        self.cfg = cfg
        self.render_mode = render_mode
        self.max_steps = int(cfg.max_steps)
        S = cfg.image_size
        self.observation_space = gym.spaces.Box(0, 255, (S, S, 3), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32)

    @staticmethod
    def _check_action(action: np.ndarray, dim: int) -> np.ndarray:
        """``action`` as a flat float32 array of ``dim`` finite numbers, or ValueError."""
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        if a.shape != (dim,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {dim} finite numbers, got {action!r}")
        return a

    # -- for the MuJoCo envs, which define ``render_image`` and ``_info`` ------------------
    def _start_episode(self, goal: np.ndarray | None) -> tuple[np.ndarray, dict[str, Any]]:
        """End of ``reset``: set the goal state (NaN when None), zero the step count and
        render the first observation: (obs, info)."""
        self._goal_state = (np.full(len(self.state_names), np.nan, np.float32) if goal is None
                            else np.asarray(goal, np.float32).copy())
        self._elapsed = 0
        self._obs = self.render_image()  # type: ignore[attr-defined]
        return self._obs.copy(), self._info()  # type: ignore[attr-defined]

    def _advance(self) -> tuple[dict[str, Any], bool, bool]:
        """After a simulated ``step``: count it, read the info and render the observation:
        (info, terminated, truncated)."""
        self._elapsed += 1
        info = self._info()  # type: ignore[attr-defined]
        terminated = info["success"]
        truncated = (not terminated) and self._elapsed >= self.max_steps
        self._obs = self.render_image()  # type: ignore[attr-defined]
        return info, terminated, truncated

    def render_sim_state(self, state: np.ndarray) -> np.ndarray:
        """The image of a saved ``get_sim_state``, leaving the simulation as it was:
        (S, S, 3) uint8. The state must come from the current layout or object placement
        (MuJoCo's integration state holds neither): reset to its task first."""
        now = self.get_sim_state()  # type: ignore[attr-defined]
        try:
            self.set_sim_state(state)  # type: ignore[attr-defined]
            return self.render_image()  # type: ignore[attr-defined]
        finally:
            self.set_sim_state(now)  # type: ignore[attr-defined]

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array" and self._obs is not None:
            return self._obs.copy()
        return None

    def _close_renderer(self) -> None:
        """Close and drop the MuJoCo offscreen renderer ``self._renderer``, if any."""
        r, self._renderer = getattr(self, "_renderer", None), None
        if r is not None:
            r.close()

    def __del__(self) -> None:
        try:
            self.close()  # type: ignore[attr-defined]
        except Exception:
            logging.getLogger(type(self).__module__).debug("close() in __del__ failed",
                                                           exc_info=True)
