"""The gymnasium surface of the block environments: registration, spaces, tasks, determinism."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pybullet")

from env_checks import (
    assert_image_spaces,
    assert_registered,
    assert_reproducible,
    check_env_passes,
)

import envs
from envs.block import BLOCK_RGB

pytestmark = pytest.mark.pybullet

NAMES = list(envs.ENV_IDS)
CONTEXT_DIMS = {"BlockS": 0, "BlockAsym": 0, "BlockParam": 1, "BlockParam8": 40}


@pytest.fixture(params=NAMES)
def name(request) -> str:
    return request.param


@pytest.fixture
def env(name):
    e = envs.make(name)
    yield e
    e.close()


def test_registered_ids_and_resolution():
    assert_registered(envs.ENV_IDS, envs.STEP_LIMITS)
    for short, env_id in envs.ENV_IDS.items():
        assert envs.resolve_env_id(short) == env_id
        assert envs.resolve_env_id(short.upper()) == env_id
        assert envs.resolve_env_id(env_id) == env_id
        assert envs.resolve_env_id(env_id.split("/")[1]) == env_id
    with pytest.raises(ValueError, match="known: BlockS .*BlockAsym.*BlockParam.*BlockParam8"):
        envs.resolve_env_id("BlockZ")


def test_make_passes_overrides_and_keeps_time_limit():
    env = envs.make("blocks", max_steps=7)
    try:
        assert env.unwrapped.max_steps == 7 and env.spec.max_episode_steps == 7
        env.reset(seed=0)
        for _ in range(7):
            _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
            assert not term
        assert trunc
    finally:
        env.close()


def test_check_env(env):
    check_env_passes(env)


def test_spaces_info_and_limits(env, name):
    u = env.unwrapped
    _, info = assert_image_spaces(env, 2, envs.STEP_LIMITS[name], 2 + CONTEXT_DIMS[name])
    if CONTEXT_DIMS[name]:
        np.testing.assert_array_equal(info["state"][2:], u.context)


def test_task_fields_and_images(env, name):
    u = env.unwrapped
    task = u.sample_task(np.random.default_rng(3))
    assert task.difficulty == u.default_difficulty
    assert task.start.shape == task.goal.shape == (2,)
    assert task.start.dtype == task.goal.dtype == np.float32
    assert task.goal_image.shape == (64, 64, 3) and task.goal_image.dtype == np.uint8
    np.testing.assert_array_equal(task.goal_image, u.render_state(task.goal, task.context))
    if CONTEXT_DIMS[name]:
        assert task.context.shape == (CONTEXT_DIMS[name],) and task.context.dtype == np.float32
        assert task.context_image.shape == (64, 64, 3)
        assert not np.all(task.context_image == BLOCK_RGB, axis=-1).any()  # no block in it
    else:
        assert task.context is None and task.context_image is None
    obs, info = env.reset(seed=0, options={"task": task})
    np.testing.assert_array_equal(obs, u.render_state(task.start))
    np.testing.assert_array_equal(info["state"][:2], task.start)
    np.testing.assert_array_equal(u.context_image(), u.render_state(np.array([99.0, 99.0])))
    # anti-aliased: the footprint (pixels the block touches) spans 5-6 px, its fully
    # covered core 3-5 px
    block = np.any(obs != u.context_image(), axis=-1)
    rows, cols = np.nonzero(block)
    assert 5 <= np.ptp(rows) + 1 <= 6 and 5 <= np.ptp(cols) + 1 <= 6
    core = np.all(obs == BLOCK_RGB, axis=-1)
    rows, cols = np.nonzero(core)
    assert 3 <= np.ptp(rows) + 1 <= 5 and 3 <= np.ptp(cols) + 1 <= 5
    with pytest.raises(ValueError, match="difficulty"):
        u.sample_task(np.random.default_rng(0), "impossible")


def test_same_seed_same_task_same_images(name):
    assert_reproducible(name, ("start", "goal", "goal_image", "context", "context_image"), 40)


def test_success_terminates_and_truncation(env, name):
    u = env.unwrapped
    task = u.sample_task(np.random.default_rng(4), "easy")
    env.reset(seed=0, options={"task": task})
    for _ in range(20):
        pos = u.block_position
        a = np.clip((task.goal - pos) / u.cfg.max_step, -1, 1).astype(np.float32)
        _, reward, term, trunc, info = env.step(a)
        assert reward == pytest.approx(-np.linalg.norm(info["state"][:2] - task.goal), abs=1e-5)
        if term:
            break
    assert term and info["success"] and not trunc
    assert np.linalg.norm(info["state"][:2] - task.goal) <= u.cfg.goal_tol
    env.reset(seed=0, options={"start": task.start, "goal": np.array([9.0, 9.0])})
    for t in range(u.max_steps):
        _, _, term, trunc, info = u.step(np.zeros(2, np.float32))
        assert not term and trunc == (t == u.max_steps - 1)
    assert not info["success"]


def test_reset_rejects_bad_input(env, name):
    u = env.unwrapped
    with pytest.raises(ValueError, match="not a free block position"):
        env.reset(options={"start": np.array([5.0, 0.0])})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        u.step(np.array([np.nan, 0.0], np.float32))
    if not CONTEXT_DIMS[name]:
        with pytest.raises(ValueError, match="no context"):
            u.render_state(np.zeros(2), context=np.zeros(1))


def test_envs_never_imports_torch_ompl_or_sibling_packages():
    import subprocess
    import sys

    code = ("import sys, envs, envs.controllers, envs.dataset, envs.figures; "
            "bad = [m for m in ('torch', 'ompl', 'training', 'elast_ompl') if m in sys.modules]; "
            "sys.exit(str(bad) if bad else 0)")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_step_limits_are_table_6_and_every_class_reads_them():
    """envs.STEP_LIMITS holds Table 6's limits (BlockParam8's 100 is ours: appendix D.7 gives
    none), registered without importing the simulators; each class's default_max_steps and
    the gymnasium registration read them there."""
    import importlib
    assert envs.STEP_LIMITS == {
        "BlockS": 100, "BlockAsym": 100, "BlockParam": 50, "BlockParam8": 100, "PlanarArm": 75,
        "Reach": 150, "Button": 75, "Drawer": 75, "Hammer": 75, "Cable": 50, "CableParam": 50}
    for short, ep in envs.ENTRY_POINTS.items():
        env_id = envs.resolve_env_id(short)
        assert gym.registry[env_id].max_episode_steps == envs.STEP_LIMITS[short], short
        module, cls = ep.split(":")
        try:
            klass = getattr(importlib.import_module(module), cls)
        except ImportError:  # metaworld or mujoco not installed
            continue
        assert klass.default_max_steps == envs.STEP_LIMITS[short], short


def test_step_limit_of_a_renamed_subclass_is_its_bases():
    """A user's subclass under a new name inherits the limit of the first class in its MRO
    whose name has an entry; a class with none anywhere must set default_max_steps."""
    from envs.base import TableStepLimit
    from envs.block import BlockParamEnv, BlockSEnv

    class Foo(BlockSEnv):
        name = "Foo"

    class Bar(Foo):
        name = "Bar"

    class Baz(BlockParamEnv):
        name = "Baz"

    assert (Foo.default_max_steps, Bar.default_max_steps, Baz.default_max_steps) == (100, 100, 50)
    env = Foo()
    try:
        assert env.max_steps == 100
    finally:
        env.close()

    class Mine:
        name = "Mine"
        default_max_steps = TableStepLimit()

    with pytest.raises(AttributeError, match="Mine.*set default_max_steps"):
        _ = Mine.default_max_steps

    class Own(Foo):
        name = "Own"
        default_max_steps = 30

    assert Own.default_max_steps == 30


def test_block_module_still_exports_its_older_names():
    """Names that lived in envs.block before the planar-scene base still import from it."""
    import envs.base
    import envs.block
    import envs.planar
    assert envs.block.Task is envs.base.Task is envs.Task
    for n in ("BACKGROUND_RGB", "OBSTACLE_RGB", "LABEL_BACKGROUND"):
        assert getattr(envs.block, n) == getattr(envs.planar, n), n


def _fresh_interpreter(code: str, **env_extra) -> subprocess.CompletedProcess:
    import os
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env={**os.environ, **env_extra},
                          cwd=os.path.dirname(__file__))


_ALL_IDS = ("import envs\n"
            "ids = [i for i in gym.registry if i.startswith('elast/')]\n"
            "want = {**envs.ENV_IDS, **envs.ARM_IDS, **envs.METAWORLD_IDS, **envs.CABLE_IDS}\n"
            "assert sorted(ids) == sorted(want.values()), ids\n"
            "print('ok')\n")


def test_gymnasium_makes_every_env_by_module_prefix_in_a_fresh_interpreter():
    """gymnasium's own ``module:id`` form imports the registrations: no ``import envs``
    needed first, even with the install's registration hook turned off."""
    code = ("import gymnasium as gym\n"
            "import sys\n"
            "assert 'envs' not in sys.modules\n"
            "env = gym.make('envs:elast/BlockS-v0')\n"
            "obs, _ = env.reset(seed=0)\n"
            "assert obs.shape == (64, 64, 3)\n"
            "env.close()\n" + _ALL_IDS)
    out = _fresh_interpreter(code, ELAST_NO_GYM_HOOK="1")
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr


def test_gymnasium_makes_elast_ids_after_install_without_importing_envs():
    """The installed ``elast_gym_hook.pth`` registers the ids when gymnasium is imported
    (gymnasium 1.x has no plugin entry points): plain ``gym.make("elast/...")`` works in a
    fresh interpreter, and nothing of ours is imported before gymnasium is."""
    code = ("import sys\n"
            "assert 'envs' not in sys.modules and 'gymnasium' not in sys.modules\n"
            "import gymnasium as gym\n"
            "env = gym.make('elast/BlockS-v0')\n"
            "obs, _ = env.reset(seed=0)\n"
            "assert obs.shape == (64, 64, 3)\n"
            "env.close()\n" + _ALL_IDS)
    out = _fresh_interpreter(code)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), (
        "is the package installed (make setup)? " + out.stderr)
    off = _fresh_interpreter("import sys, gymnasium\nprint('envs' in sys.modules)\n",
                             ELAST_NO_GYM_HOOK="1")
    assert off.stdout.strip() == "False", off.stderr
