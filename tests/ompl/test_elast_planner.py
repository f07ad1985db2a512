"""ELAST as an ob.Planner under oc.SimpleSetup."""

import time

import numpy as np
import pytest
from ompl import base as ob
from ompl import control as oc

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.elast import ELAST
from elast_ompl.planner.result import REPLAY_ATOL, PlanStatus
from elast_ompl.planner.search import plan
from elast_ompl.planner.tree import EdgeKind
from elast_ompl.problem import build_problem
from elast_ompl.propagator import LatentPropagator
from elast_ompl.spaces import make_control_space, make_state_space, new_state, path_to_arrays
from elast_ompl.validity import bounds_checker


def test_exact_solution_is_added_to_the_problem_definition(fake, query):
    cfg = ElastCfg(n_iter=8000, seed=1)
    with build_problem(fake, *query, cfg, planner="elast") as prob:
        res = prob.solve()
        ss = prob.ss
        assert res.exact and ss.haveExactSolutionPath()
        assert ss.getLastPlannerStatus() == ob.PlannerStatus.EXACT_SOLUTION
        lat, act, dur = path_to_arrays(ss.getSolutionPath(), 16, 2)
        assert np.allclose(lat, res.latents, atol=1e-6) and np.allclose(act, res.actions)
        assert np.all(dur == 1.0)
        assert prob.goal.isSatisfied(ss.getSolutionPath().getState(lat.shape[0] - 1))
        assert fake.wall_crossings(lat) == 0
        tree = prob.planner.tree_arrays()
        assert tree.n_nodes == res.n_nodes and tree.states.shape == (res.n_nodes, 16)
        assert prob.planner.last_result is res
    # the numpy entry gives the same plan for the same seed
    direct = plan(fake, *query, cfg, goal_radius=prob.goal_radius)
    assert np.array_equal(direct.latents, res.latents)


def test_approximate_solution_is_flagged(fake, query):
    z_goal = fake.embed(np.array([[1.6, 0.0]]))[0]
    with build_problem(fake, query[0], z_goal, ElastCfg(n_iter=1500), planner="elast") as prob:
        res = prob.solve()
        pdef = prob.ss.getProblemDefinition()
        assert res.status is PlanStatus.APPROXIMATE
        assert prob.ss.getLastPlannerStatus() == ob.PlannerStatus.APPROXIMATE_SOLUTION
        assert pdef.hasApproximateSolution() and not pdef.hasExactSolution()
        assert pdef.getSolutionDifference() == pytest.approx(res.goal_distance, rel=1e-6)


def test_time_limit_holds_under_simplesetup(fake, query):
    with build_problem(fake, *query, ElastCfg(n_iter=10**7), planner="elast") as prob:
        t0 = time.perf_counter()
        status = prob.ss.solve(0.2)
        assert time.perf_counter() - t0 < 0.5
        assert status in (ob.PlannerStatus.EXACT_SOLUTION, ob.PlannerStatus.APPROXIMATE_SOLUTION)
        assert prob.planner.last_result.n_iter_done < 10**7


def test_user_built_simplesetup(fake, query):
    """ELAST on a SimpleSetup wired by hand, with setStartAndGoalStates."""
    space = make_state_space(fake.calibration, 16)
    cspace = make_control_space(space, fake.action_low, fake.action_high)
    ss = oc.SimpleSetup(cspace)
    si = ss.getSpaceInformation()
    si.setPropagationStepSize(1.0)
    si.setMinMaxControlDuration(1, 1)
    ss.setStatePropagator(LatentPropagator(fake))
    ss.setStateValidityChecker(bounds_checker(space))
    ss.setStartAndGoalStates(new_state(si, query[0]), new_state(si, query[1]), 0.15)
    planner = ELAST(si, fake, ElastCfg(n_iter=8000))
    ss.setPlanner(planner)
    for _ in range(2):  # a second solve is a fresh query (start states re-read)
        assert ss.solve(5.0) == ob.PlannerStatus.EXACT_SOLUTION
        assert planner.last_result.exact
    ss.clear()
    assert planner.last_result is None and planner.tree_arrays() is None
    del planner, ss, si, cspace, space


def test_start_outside_the_bounds_is_an_invalid_start(fake, query):
    z_far = fake.embed(np.array([[3.0, 3.0]]))[0]
    with build_problem(fake, z_far, query[1], planner="elast") as prob:
        res = prob.solve()
        assert prob.ss.getLastPlannerStatus() == ob.PlannerStatus.INVALID_START
        assert res.status is PlanStatus.TIMEOUT and "invalid start" in res.message.lower()


def test_start_equal_to_goal(fake, query):
    with build_problem(fake, query[0], query[0], planner="elast") as prob:
        res = prob.solve()
        assert res.exact and res.trivial and prob.ss.haveExactSolutionPath()
        assert prob.ss.getSolutionPath().getStateCount() == 1


def test_rewired_edges_are_reported(fake, query):
    with build_problem(fake, *query, ElastCfg(n_iter=8000), planner="elast") as prob:
        res = prob.solve()
        policy = res.edge_kinds != EdgeKind.PROPAGATED
        assert policy.any() and res.edge_kinds[-1] == EdgeKind.GOAL
        assert res.replay_error.shape == (len(res.actions),)
        # the fake's policy is its exact inverse dynamics, so even policy edges replay to
        # float32 round-off; OMPL's check() compares at float epsilon and may still say no
        assert np.all(res.replay_error < REPLAY_ATOL)
        assert isinstance(prob.ss.getSolutionPath().check(), bool)


def test_repeated_solves_are_independent_fresh_planners_reproduce(fake, query):
    with build_problem(fake, *query, ElastCfg(n_iter=1000)) as prob:
        trees = []
        for _ in range(2):
            prob.set_planner("elast")  # a fresh instance
            trees.append(prob.solve().tree.states)
        again = prob.solve().tree.states  # the same instance, second solve: next seed
    assert np.array_equal(trees[0], trees[1])
    assert again.shape != trees[1].shape or not np.array_equal(again, trees[1])
