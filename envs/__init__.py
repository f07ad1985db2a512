"""Simulated environments of ELAST (appendix B), their test cases and their random datasets.

Importing ``envs`` registers four gymnasium environments (PyBullet, DIRECT mode):

=================  =========================  ==========  =====================================
short name         id                         step limit  context (appended to info["state"])
=================  =========================  ==========  =====================================
``BlockS``         ``elast/BlockS-v0``        100         none
``BlockAsym``      ``elast/BlockAsym-v0``     100         none
``BlockParam``     ``elast/BlockParam-v0``    50          wall x position (1)
``BlockParam8``    ``elast/BlockParam8-v0``   100         8 rectangles x (cx, cy, hw, hh, theta)
=================  =========================  ==========  =====================================

Quick start::

    import numpy as np
    import envs

    env = envs.make("BlockS")                      # or "elast/BlockS-v0"
    task = env.unwrapped.sample_task(np.random.default_rng(0), "hard")
    obs, info = env.reset(seed=0, options={"task": task})   # obs: (64, 64, 3) uint8
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["state"], info["success"]                 # true (x, y), goal reached?
    env.unwrapped.geodesic_distance(info["state"][:2], task.goal)

    result = envs.collect("BlockS", "data/blocks")  # appendix Table 4 sizes, resumable
    data = envs.load_dataset("data/blocks", "BlockS")

See docs/ENVIRONMENTS.md for the design, the dataset format and the measurements. This
package never imports training, elast_ompl, torch or ompl.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.block import (
    BlockAsymEnv,
    BlockCfg,
    BlockEnv,
    BlockParam8Env,
    BlockParamEnv,
    BlockSEnv,
    Task,
)

ENV_IDS: dict[str, str] = {
    "BlockS": "elast/BlockS-v0",
    "BlockAsym": "elast/BlockAsym-v0",
    "BlockParam": "elast/BlockParam-v0",
    "BlockParam8": "elast/BlockParam8-v0",
}
_ENTRY_POINTS: dict[str, type[BlockEnv]] = {
    "BlockS": BlockSEnv,
    "BlockAsym": BlockAsymEnv,
    "BlockParam": BlockParamEnv,
    "BlockParam8": BlockParam8Env,
}


def _register() -> None:
    for short, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            cls = _ENTRY_POINTS[short]
            gym.register(id=env_id, entry_point=f"{cls.__module__}:{cls.__name__}",
                         max_episode_steps=cls.default_max_steps)


_register()


def resolve_env_id(name: str) -> str:
    """Full gymnasium id of an environment: ``"BlockS"`` (any case), ``"BlockS-v0"`` or
    ``"elast/BlockS-v0"`` -> ``"elast/BlockS-v0"``. Raises ValueError listing the known names."""
    key = str(name).strip().lower()
    for short, env_id in ENV_IDS.items():
        if key in (short.lower(), env_id.lower(), env_id.split("/")[1].lower()):
            return env_id
    known = ", ".join(f"{s} ({i})" for s, i in ENV_IDS.items())
    raise ValueError(f"unknown environment {name!r}; known: {known}")


def short_name(name: str) -> str:
    """``"elast/BlockS-v0"`` (or any name ``resolve_env_id`` accepts) -> ``"BlockS"``."""
    env_id = resolve_env_id(name)
    return next(s for s, i in ENV_IDS.items() if i == env_id)


def make(name: str, **kwargs: Any) -> gym.Env:
    """``gymnasium.make`` on the resolved id. Keyword arguments go to the environment
    (``render_mode``, ``cfg``, or any ``BlockCfg`` field such as ``max_steps``)."""
    steps = kwargs.get("max_steps")
    if steps is None and kwargs.get("cfg") is not None:
        steps = kwargs["cfg"].max_steps
    if steps is not None and "max_episode_steps" not in kwargs:
        kwargs["max_episode_steps"] = steps  # keep gymnasium's TimeLimit in step with the env
    return gym.make(resolve_env_id(name), **kwargs)


# dataset imports resolve_env_id lazily, so importing it here, after the definitions, is safe
from envs.dataset import (  # noqa: E402
    CollectResult,
    CoverageResult,
    Dataset,
    collect,
    coverage,
    load_dataset,
)

__all__ = [
    "ENV_IDS",
    "BlockAsymEnv",
    "BlockCfg",
    "BlockEnv",
    "BlockParam8Env",
    "BlockParamEnv",
    "BlockSEnv",
    "CollectResult",
    "CoverageResult",
    "Dataset",
    "Task",
    "collect",
    "coverage",
    "load_dataset",
    "make",
    "resolve_env_id",
    "short_name",
]
