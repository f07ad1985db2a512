import pytest

from elast_ompl.planner.cfg import PLANNER_DEFAULTS, ElastCfg, env_defaults, resolve_goal_radius


def test_table3_defaults():
    cfg = ElastCfg()
    assert (cfg.p_uniform, cfg.p_sparse, cfg.p_goal) == (0.2, 0.78, 0.02)
    assert (cfg.r_neigh_scale, cfg.r_discard_scale) == (1.5, 0.5)
    # Drawer, Button and Hammer replan every 25 steps, not A.1.2's 50 (Hammer's: 3), with
    # their held expansions and the plan executor (chosen on validation cases;
    # docs/PLANNER.md); Button's n_iter 10000, Hammer's 30000 (validation cases)
    expect = {"BlockS": (10000, 50), "Drawer": (10000, 25), "Button": (10000, 25),
              # BlockAsym and PlanarArm: 10000, not Table 3's 5000 (measured; docs/PLANNER.md)
              "Reach": (7500, 25), "Hammer": (30000, 25), "BlockAsym": (10000, 25),
              "BlockParam": (5000, 25), "BlockParam8": (5000, 25), "PlanarArm": (10000, 25),
              "Cable": (5000, 25), "CableParam": (5000, 25)}
    assert set(PLANNER_DEFAULTS) == set(expect)
    for env, (n_iter, n_replan) in expect.items():
        d = env_defaults(env)
        assert (d.n_iter, d.n_replan) == (n_iter, n_replan)
    assert ElastCfg.for_env("Reach", seed=3).n_iter == 7500
    # Table 6's step limits are the environments' (envs.STEP_LIMITS, tests/envs), not here
    assert not hasattr(env_defaults("Reach"), "n_max")


def test_the_goal_radius_is_set_or_r_neigh():
    """One rule for every planner (ELAST, the OMPL goal, CEM, collocation): the radius
    given, else r_neigh = r_neigh_scale d_avg."""
    assert resolve_goal_radius(None, 2.0) == 3.0  # Table 3's 1.5 d_avg
    assert resolve_goal_radius(None, 2.0, r_neigh_scale=1.0) == 2.0
    assert resolve_goal_radius(0.5, 2.0) == 0.5


def test_unknown_env_lists_the_known_ones():
    with pytest.raises(KeyError, match="BlockS"):
        env_defaults("Blocks")


@pytest.mark.parametrize("bad", [{"tau_t": 4}, {"tau_e": 90}, {"p_goal": 0.5},
                                 {"batch_size": 0}, {"n_iter": -1}, {"goal_radius": 0.0},
                                 {"r_discard_scale": 2.0}, {"index_dims": 7}])
def test_invalid_values_are_refused(bad):
    with pytest.raises(ValueError, match="invalid ElastCfg"):
        ElastCfg(**bad)


def test_replace_validates_again():
    assert ElastCfg().replace(n_iter=10).n_iter == 10
    with pytest.raises(ValueError):
        ElastCfg().replace(p_uniform=0.9)


def test_per_environment_overrides_reach_nested_configs():
    pytest.importorskip("torch")
    from training.config import apply_overrides, profile
    cfg = profile("quick", env_id="elast/PlanarArm-v0", use_context=True)
    assert cfg.encoder_context == "difference"
    out = apply_overrides(cfg, {"policy": {"iterations": 7}, "seed": 3})
    assert out.policy.iterations == 7 and out.policy.hidden == cfg.policy.hidden
    assert out.seed == 3 and cfg.policy.iterations != 7
    # PlanarArm's quick-only budget for the dynamics and the policy (QUICK_OVERRIDES)
    assert cfg.ensemble.iterations == cfg.policy.iterations == 200_000
    assert cfg.density.iterations == profile("quick").density.iterations
    paper = profile("paper", env_id="elast/PlanarArm-v0", use_context=True)
    assert paper.ensemble.iterations == 500_000 and paper.encoder_context == "difference"
