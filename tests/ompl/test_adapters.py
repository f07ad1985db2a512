"""The thin OMPL adapters: spaces and converter, propagator, validity, goal."""

import numpy as np
import pytest
from ompl import base as ob
from ompl import control as oc

from elast_ompl.goals import goal_latent, make_goal
from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.transitions import ModelOutputError
from elast_ompl.problem import build_problem
from elast_ompl.propagator import LatentPropagator
from elast_ompl.spaces import (
    arrays_to_path,
    make_control_space,
    make_space_information,
    make_state_space,
    new_state,
    path_to_arrays,
    read_state,
)
from elast_ompl.testing import FakeLatentModel
from elast_ompl.validity import bounds_checker


def test_state_space_and_converter_roundtrip(fake):
    space = make_state_space(fake.calibration, 16)
    cspace = make_control_space(space, fake.action_low, fake.action_high)
    si = make_space_information(space, cspace)
    assert si.getPropagationStepSize() == 1.0
    assert (si.getMinControlDuration(), si.getMaxControlDuration()) == (1, 1)
    b = space.getBounds()
    assert np.allclose(b.low, fake.calibration.z_low)
    assert np.allclose(b.high, fake.calibration.z_high)
    z = fake.embed(np.array([[0.3, -0.2]]))[0]
    s = new_state(si, z)
    assert np.array_equal(read_state(s, 16), z)
    lat = fake.embed(np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.05]]))
    act = np.array([[0.5, 0.0], [0.5, 0.3]], np.float32)
    path = arrays_to_path(si, lat, act)
    assert path.getStateCount() == 3 and path.getControlCount() == 2
    lat2, act2, dur = path_to_arrays(path, 16, 2)
    assert np.array_equal(lat2, lat) and np.allclose(act2, act) and np.all(dur == 1.0)
    with pytest.raises(ValueError):
        arrays_to_path(si, lat, act[:1])
    with pytest.raises(ValueError):
        make_state_space(fake.calibration, 8)


def test_propagator_writes_rejected_transitions_out_of_bounds(fake):
    with build_problem(fake, *fake.embed(np.array([[-0.3, 0.0], [0.3, 0.0]]))) as prob:
        si, prop = prob.si, prob.propagator
        valid = bounds_checker(prob.space)
        start, result = si.allocState(), si.allocState()
        ctrl_path = arrays_to_path(si, np.zeros((2, 16)), np.zeros((1, 2)))
        c = ctrl_path.getControl(0)
        # a free step
        start[0:16] = fake.embed(np.array([[-0.5, 0.0]]))[0].tolist()
        c[0], c[1] = 1.0, 0.0
        prop(start, c, 1.0, result)
        assert valid(result)
        assert np.allclose(fake.positions(read_state(result, 16)[None])[0], [-0.35, 0.0], atol=1e-5)
        # a step across the wall: density-rejected
        start[0:16] = fake.embed(np.array([[-0.1, 0.0]]))[0].tolist()
        prop(start, c, 1.0, result)
        assert not valid(result) and not si.satisfiesBounds(result)
        # a step off the data's support: variance-rejected
        start[0:16] = fake.embed(np.array([[0.85, 0.6]]))[0].tolist()
        prop(start, c, 1.0, result)
        assert not valid(result)
        assert prop.n_calls == 3 and prop.n_rejected == 2
        # through SpaceInformation, as the planners call it
        start[0:16] = fake.embed(np.array([[-0.5, 0.0]]))[0].tolist()
        si.propagate(start, c, 1, result)
        assert valid(result) and prop.n_calls == 4
        del start, result, c, ctrl_path


def test_propagator_without_rejection_lets_the_wall_pass(fake):
    prop = LatentPropagator(fake, ElastCfg(use_rejection=False))
    z = fake.embed(np.array([[-0.1, 0.0]]))
    nxt, ok = prop.step(z, np.array([[1.0, 0.0]], np.float32))
    assert ok and fake.wall_crossings(np.vstack([z, nxt])) == 1


def test_propagator_raises_on_nan():
    prop = LatentPropagator(FakeLatentModel(nan_after=0, n_calibration=2000))
    with pytest.raises(ModelOutputError, match="NaN"):
        prop.step(np.zeros((1, 16), np.float32), np.zeros((1, 2), np.float32))


def test_goal_roundtrip_and_threshold(fake, query):
    with build_problem(fake, *query) as prob:
        goal = make_goal(prob.si, query[1], 0.2)
        z, r = goal_latent(goal, 16)
        assert np.array_equal(z, query[1]) and r == pytest.approx(0.2)
        near = new_state(prob.si, query[1] + 0.01)
        assert goal.isSatisfied(near)
        with pytest.raises(TypeError):
            goal_latent(ob.GoalRegion, 16)
        with pytest.raises(ValueError):
            make_goal(prob.si, query[1], 0.0)
        del goal, near


def test_problem_closes_cleanly(fake, query):
    prob = build_problem(fake, *query, planner="rrt")
    assert isinstance(prob.ss, oc.SimpleSetup) and not prob.closed
    prob.close()
    prob.close()
    assert prob.closed and prob.ss is None
    with pytest.raises(RuntimeError, match="closed"):
        prob.solve()
