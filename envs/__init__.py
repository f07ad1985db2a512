"""Simulated environments of ELAST (appendix B), their test cases and their random datasets.

Importing ``envs`` registers every environment with gymnasium, without importing pybullet or
mujoco (the class of an environment loads when it is made). Four block environments
(PyBullet, DIRECT mode):

=================  =========================  ==========  =====================================
short name         id                         step limit  context (appended to info["state"])
=================  =========================  ==========  =====================================
``BlockS``         ``elast/BlockS-v0``        100         none
``BlockAsym``      ``elast/BlockAsym-v0``     100         none
``BlockParam``     ``elast/BlockParam-v0``    50          wall x position (1)
``BlockParam8``    ``elast/BlockParam8-v0``   100         8 rectangles x (cx, cy, hw, hh, theta)
=================  =========================  ==========  =====================================

two PyBullet arms with the same API (``envs.arm``, ``envs.reach``; positions are joint angles
and the end-effector's position):

=================  =========================  ==========  =====================================
``PlanarArm``      ``elast/PlanarArm-v0``     75          3 discs x (cx, cy, r)
``Reach``          ``elast/Reach-v0``         150         none (Franka Panda, T obstacle)
=================  =========================  ==========  =====================================

and three Metaworld v3 tasks (MuJoCo, ``envs.metaworld_tasks``; metaworld and mujoco are
imported only when one is made): ``Button`` (``elast/Button-v0``), ``Drawer``
(``elast/Drawer-v0``) and ``Hammer`` (``elast/Hammer-v0``), 75 steps each, 4-d actions;
and two cable tasks (MuJoCo's cable model, ``envs.cable``; mujoco imported only when one is
made): ``Cable`` (``elast/Cable-v0``, 4 fixed posts) and ``CableParam``
(``elast/CableParam-v0``, 2 posts at random x-y positions: 4 context floats), 50 steps each.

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

# The environment classes load on first use (PEP 562): ``import envs`` (the ids, datasets,
# ``resolve_env_id``) needs neither pybullet nor mujoco; ``envs.make`` imports the one asked.
_LAZY = {"PlanarArmCfg": "envs.arm", "PlanarArmEnv": "envs.arm", "BlockAsymEnv": "envs.block",
         "BlockCfg": "envs.block", "BlockEnv": "envs.block", "BlockParam8Env": "envs.block",
         "BlockParamEnv": "envs.block", "BlockSEnv": "envs.block", "Task": "envs.base",
         "PlanarSceneEnv": "envs.planar", "ReachCfg": "envs.reach", "ReachEnv": "envs.reach"}


def __getattr__(name: str):
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'envs' has no attribute {name!r}") from None
    import importlib
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


ENV_IDS: dict[str, str] = {
    "BlockS": "elast/BlockS-v0",
    "BlockAsym": "elast/BlockAsym-v0",
    "BlockParam": "elast/BlockParam-v0",
    "BlockParam8": "elast/BlockParam8-v0",
}
ARM_IDS: dict[str, str] = {
    "PlanarArm": "elast/PlanarArm-v0",
    "Reach": "elast/Reach-v0",
}
# by name only: importing envs must not import metaworld or mujoco
METAWORLD_IDS: dict[str, str] = {
    "Button": "elast/Button-v0",
    "Drawer": "elast/Drawer-v0",
    "Hammer": "elast/Hammer-v0",
}
# by name only: importing envs must not import mujoco
CABLE_IDS: dict[str, str] = {
    "Cable": "elast/Cable-v0",
    "CableParam": "elast/CableParam-v0",
}
#: each environment's class, as gymnasium's entry point
ENTRY_POINTS: dict[str, str] = {
    "BlockS": "envs.block:BlockSEnv", "BlockAsym": "envs.block:BlockAsymEnv",
    "BlockParam": "envs.block:BlockParamEnv", "BlockParam8": "envs.block:BlockParam8Env",
    "PlanarArm": "envs.arm:PlanarArmEnv", "Reach": "envs.reach:ReachEnv",
    "Button": "envs.metaworld_tasks:ButtonEnv", "Drawer": "envs.metaworld_tasks:DrawerEnv",
    "Hammer": "envs.metaworld_tasks:HammerEnv", "Cable": "envs.cable:CableEnv",
    "CableParam": "envs.cable:CableParamEnv",
}
#: appendix Table 6: steps before an episode is truncated, the one place they are written:
#: gymnasium's ``max_episode_steps`` and every class's ``default_max_steps``
#: (``envs.base.TableStepLimit``) read them here
STEP_LIMITS: dict[str, int] = {
    "BlockS": 100, "BlockAsym": 100, "BlockParam": 50, "BlockParam8": 100, "PlanarArm": 75,
    "Reach": 150, "Button": 75, "Drawer": 75, "Hammer": 75, "Cable": 50, "CableParam": 50,
}


def _all_ids() -> dict[str, str]:
    return {**ENV_IDS, **ARM_IDS, **METAWORLD_IDS, **CABLE_IDS}


def _register() -> None:
    for short, env_id in _all_ids().items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=ENTRY_POINTS[short],
                         max_episode_steps=STEP_LIMITS[short])


_register()


def resolve_env_id(name: str) -> str:
    """Full gymnasium id of an environment: ``"BlockS"`` (any case), ``"BlockS-v0"`` or
    ``"elast/BlockS-v0"`` -> ``"elast/BlockS-v0"``. Raises ValueError listing the known names."""
    key = str(name).strip().lower()
    for short, env_id in _all_ids().items():
        if key in (short.lower(), env_id.lower(), env_id.split("/")[1].lower()):
            return env_id
    known = ", ".join(f"{s} ({i})" for s, i in _all_ids().items())
    raise ValueError(f"unknown environment {name!r}; known: {known}")


def short_name(name: str) -> str:
    """``"elast/BlockS-v0"`` (or any name ``resolve_env_id`` accepts) -> ``"BlockS"``."""
    env_id = resolve_env_id(name)
    return next(s for s, i in _all_ids().items() if i == env_id)


def difficulties(name: str) -> tuple[str, ...]:
    """The test-case difficulties of an environment (``sample_task``'s), without making it
    (Metaworld and cable classes are imported, their simulators are not started)."""
    import importlib
    module, cls = gym.registry[resolve_env_id(name)].entry_point.split(":")
    return tuple(getattr(importlib.import_module(module), cls).difficulties)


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
    "ARM_IDS",
    "CABLE_IDS",
    "ENTRY_POINTS",
    "ENV_IDS",
    "METAWORLD_IDS",
    "STEP_LIMITS",
    "BlockAsymEnv",
    "BlockCfg",
    "BlockEnv",
    "BlockParam8Env",
    "BlockParamEnv",
    "BlockSEnv",
    "CollectResult",
    "CoverageResult",
    "Dataset",
    "PlanarArmCfg",
    "PlanarArmEnv",
    "PlanarSceneEnv",
    "ReachCfg",
    "ReachEnv",
    "Task",
    "collect",
    "difficulties",
    "coverage",
    "load_dataset",
    "make",
    "resolve_env_id",
    "short_name",
]
