"""OMPL's stock control planners on the same latent problem, with the same rejection."""

import numpy as np
import pytest
from ompl import control as oc

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.result import REPLAY_ATOL, PlanStatus
from elast_ompl.problem import PLANNER_NAMES, build_problem, make_planner, plan_with


@pytest.mark.parametrize("name", ["rrt", "est", "kpiece1"])
def test_stock_planner_goes_around_the_wall(fake, query, name):
    # seeded (cfg.seed 0, reseed_ompl): the run is the same every time. Over seeds 0-19
    # EST missed the goal within 60000 propagations once, KPIECE1 once in seeds 0-5; the
    # budget is large because they stop at the first exact solution
    res = plan_with(name, fake, *query, ElastCfg(n_iter=60000), time_limit=30.0,
                    reseed_ompl=True)
    assert res.exact, res.summary()
    assert res.planner == name and res.n_iter_done > 0 and res.n_nodes > 1
    assert fake.wall_crossings(res.latents) == 0
    assert res.goal_distance <= 1.5 * fake.calibration.d_avg + 1e-6  # the goal threshold
    assert np.all(res.edge_kinds == 1) and np.all(res.replay_error < REPLAY_ATOL)
    # every propagated state passed the same rejection ELAST applies
    thr = fake.calibration.log_density_thresholds[2]
    assert np.all(fake.log_density(res.latents[:-1], res.latents[1:]) >= thr)


@pytest.mark.parametrize("name", ["est", "kpiece1"])
def test_stock_planner_is_reproducible_from_the_seed(fake, query, name):
    """With reseed_ompl, cfg.seed seeds OMPL's generators: same seed, same plan; another
    seed, another tree."""
    def run(seed):
        return plan_with(name, fake, *query, ElastCfg(n_iter=1500, seed=seed),
                         reseed_ompl=True)
    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a.latents, b.latents) and a.n_nodes == b.n_nodes
    assert not (np.array_equal(a.latents, c.latents) and a.n_nodes == c.n_nodes)


def test_without_rejection_rrt_is_free_to_cross(fake, query):
    """The wall is enforced by the propagator's rejection alone: turning it off lets RRT
    through (a crossing is then overwhelmingly likely within a few seeds)."""
    crossed = 0
    for seed in range(3):
        res = plan_with("rrt", fake, *query,
                        ElastCfg(n_iter=20000, use_rejection=False, seed=seed), time_limit=5.0,
                        reseed_ompl=True)
        crossed += fake.wall_crossings(res.latents)
    assert crossed > 0


def test_iteration_budget_is_respected(fake, query):
    res = plan_with("est", fake, query[0], fake.embed(np.array([[1.6, 0.0]]))[0],
                    ElastCfg(n_iter=300), reseed_ompl=True)
    assert res.n_iter_done == 300 and res.status is PlanStatus.APPROXIMATE


def test_make_planner_names(fake, query):
    with build_problem(fake, *query) as prob:
        for name in PLANNER_NAMES:
            p = make_planner(name, prob.si, fake)
            assert p.getName().lower() == name
            del p
        assert isinstance(make_planner("RRT", prob.si), oc.RRT)
        with pytest.raises(ValueError, match="unknown planner"):
            make_planner("sst", prob.si)
        with pytest.raises(ValueError, match="needs the model"):
            make_planner("elast", prob.si)


def test_start_equal_to_goal_for_a_stock_planner(fake, query):
    res = plan_with("kpiece1", fake, query[0], query[0])
    assert res.exact and res.trivial and res.actions.shape == (0, 2)


def test_planning_leaves_ompl_s_process_settings_alone(fake, query):
    """OMPL's log level and global seed change only when asked for (quiet, reseed_ompl):
    without reseed_ompl the caller's seeding decides the stock plan, not cfg.seed."""
    from ompl import util as ou

    from elast_ompl.problem import quiet_ompl, seed_ompl

    def est(seed, **kw):
        return plan_with("est", fake, *query, ElastCfg(n_iter=300, seed=seed), **kw)
    quiet_ompl("error")
    try:
        seed_ompl(41)
        a = est(7)
        seed_ompl(41)
        b = est(8)
        assert ou.getLogLevel() == ou.LOG_ERROR
        c = est(41, quiet=True, reseed_ompl=True)
        assert ou.getLogLevel() == ou.LOG_WARN
    finally:
        quiet_ompl("warn")
    assert np.array_equal(a.latents, b.latents) and np.array_equal(a.latents, c.latents)
    assert not np.array_equal(a.latents, est(8, reseed_ompl=True).latents)
