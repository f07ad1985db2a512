"""Checks every environment family's tests share: one instance of each env per module,
lazy registration, the message for a missing simulator, gymnasium's ``check_env`` and
bitwise reproducibility under a seed. Imported by the test modules of this folder."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterable, Mapping

import gymnasium as gym
import numpy as np
import pytest

import envs


def require(module: str) -> None:
    """Skip the calling test module when ``module`` does not import (a broken mujoco raises
    OSError on import, not ImportError, so ``pytest.importorskip`` would not do)."""
    try:
        __import__(module)
    except (ImportError, OSError) as e:
        pytest.skip(f"{module} unavailable: {e}", allow_module_level=True)


def made_fixture(names: Iterable[str]):
    """A module-scoped fixture ``made``: {name: env} made once, closed after the module."""
    names = list(names)

    @pytest.fixture(scope="module")
    def made():
        out = {n: envs.make(n) for n in names}
        yield out
        for e in out.values():
            e.close()

    return made


def assert_registered(ids: Mapping[str, str], step_limits: Mapping[str, int],
                      lazy_modules: tuple[str, ...] = ()) -> None:
    """Every short name is registered under its id with its Table 6 step limit, resolves
    case-insensitively both ways, and ``import envs`` imports none of ``lazy_modules``."""
    for short, env_id in ids.items():
        assert env_id in gym.registry
        assert gym.registry[env_id].max_episode_steps == step_limits[short]
        assert envs.resolve_env_id(short.lower()) == env_id
        assert envs.short_name(env_id) == short
    if lazy_modules:
        code = (f"import sys, envs; bad = [m for m in {lazy_modules!r} if m in sys.modules]; "
                "sys.exit(str(bad) if bad else 0)")
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def assert_missing_module_says_install(module: str, env_name: str, expected: str) -> None:
    """With ``module`` unimportable, ``envs.make(env_name)`` raises an ImportError whose
    message contains ``expected`` (the pip command)."""
    code = (f"import sys; sys.modules[{module!r}] = None\n"
            "import envs\n"
            f"try:\n    envs.make({env_name!r})\n"
            "except ImportError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    assert expected in out


def assert_image_spaces(env: gym.Env, action_dim: int, max_steps: int,
                        state_dim: int) -> tuple[np.ndarray, dict]:
    """64x64 RGB uint8 observations, actions in [-1, 1]^action_dim, the step limit on the env
    and its TimeLimit, and a seeded reset's float32 state of ``state_dim`` named entries.
    Returns that reset's (obs, info)."""
    u = env.unwrapped
    assert env.observation_space == gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    assert env.action_space == gym.spaces.Box(-1, 1, (action_dim,), np.float32)
    assert u.max_steps == max_steps and env.spec.max_episode_steps == max_steps
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.uint8 and obs.shape == (64, 64, 3)
    assert info["state"].dtype == np.float32 and info["state"].shape == (state_dim,)
    assert len(u.state_names) == state_dim and isinstance(info["success"], bool)
    return obs, info


def check_env_passes(env: gym.Env) -> None:
    from gymnasium.utils.env_checker import check_env

    check_env(env.unwrapped, skip_render_check=True)


def assert_reproducible(name: str, fields: Iterable[str], n_actions: int, *,
                        seeded_reset: bool = True) -> None:
    """Two instances draw the same task from the same seed (every task field in ``fields``
    equal, None included), a seeded reset gives the same first image (``seeded_reset``),
    the same actions give the same images, states and rewards, and drawing another task
    in between does not leak into a replay of the first one."""
    a, b = envs.make(name), envs.make(name)
    try:
        ta = a.unwrapped.sample_task(np.random.default_rng(11))
        tb = b.unwrapped.sample_task(np.random.default_rng(11))
        for field in fields:
            va, vb = getattr(ta, field), getattr(tb, field)
            if va is None:
                assert vb is None, field
            else:
                np.testing.assert_array_equal(va, vb, err_msg=field)
        if seeded_reset:
            np.testing.assert_array_equal(a.reset(seed=5)[0], b.reset(seed=5)[0])
        actions = np.random.default_rng(2).uniform(
            -1, 1, (n_actions, a.action_space.shape[0])).astype(np.float32)
        oa, _ = a.reset(seed=0, options={"task": ta})
        ob, _ = b.reset(seed=0, options={"task": ta})
        np.testing.assert_array_equal(oa, ob)
        first = []
        for act in actions:
            oa, ra, _, _, ia = a.step(act)
            ob, rb, _, _, ib = b.step(act)
            np.testing.assert_array_equal(oa, ob)
            np.testing.assert_array_equal(ia["state"], ib["state"])
            assert ra == rb
            first.append(ia["state"])
        a.unwrapped.sample_task(np.random.default_rng(5))
        a.reset(seed=0, options={"task": ta})
        again = [a.step(act) for act in actions]
        np.testing.assert_array_equal(np.stack([s[4]["state"] for s in again]), np.stack(first))
        np.testing.assert_array_equal(again[-1][0], oa)
    finally:
        a.close()
        b.close()
