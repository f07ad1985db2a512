"""ELAST honours the validity checker a user sets on the SpaceInformation, as OMPL's own
planners do: a latent region the user forbids is never entered by a tree edge."""

from __future__ import annotations

import numpy as np
import pytest
from ompl import base as ob

from elast_ompl import ElastCfg
from elast_ompl.problem import build_problem

# the region just above the fake's wall (x in [-0.05, 0.05], y up to 0.4): the shortest way
# round the wall goes through it; the support ends at 0.9, so a way round remains above it
BOX = ((-0.35, 0.35), (0.35, 0.75))


def _in_box(p: np.ndarray) -> np.ndarray:
    (x0, x1), (y0, y1) = BOX
    return (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)


def _edges_enter_box(fake, latents: np.ndarray, n: int = 20) -> int:
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    pts = latents[:-1, None] + t * (latents[1:, None] - latents[:-1, None])
    return int(_in_box(fake.positions(pts.reshape(-1, latents.shape[1]))).sum())


def _solve(fake, query, planner: str, forbid: bool, n_iter: int):
    dim = fake.latent_dim

    def valid(state) -> bool:  # the user's checker: bounds, and not in the box
        if not prob.space.satisfiesBounds(state):  # (a rejected propagation lies far out)
            return False
        return not _in_box(fake.positions(np.asarray(state[0:dim], np.float32)[None]))[0]

    with build_problem(fake, *query, ElastCfg(n_iter=n_iter), planner=planner,
                       reseed_ompl=True) as prob:
        if forbid:
            prob.ss.setStateValidityChecker(valid)
            # fine enough that no edge clips a corner of the box between two checked states
            prob.si.setStateValidityCheckingResolution(0.002)
        return prob.solve(time_limit=None)


@pytest.mark.parametrize("planner", ["elast", "rrt"])
def test_a_forbidden_region_is_never_entered(fake, query, planner):
    res = _solve(fake, query, planner, forbid=True, n_iter=20000 if planner == "elast" else 60000)
    assert res.exact, res.summary()
    assert not _in_box(fake.positions(res.latents)).any()
    assert _edges_enter_box(fake, res.latents) == 0
    assert fake.wall_crossings(res.latents) == 0  # the learned rejection still holds
    if planner == "elast":
        assert res.n_rejected_invalid > 0  # the user's checker did the refusing


def test_without_the_checker_elast_takes_the_short_way_through_the_region(fake, query):
    """The control: the region lies on the shortest way, so the test above tests something."""
    res = _solve(fake, query, "elast", forbid=False, n_iter=20000)
    assert res.exact
    assert _edges_enter_box(fake, res.latents) > 0
    assert res.n_rejected_invalid == 0


def test_an_invalid_start_is_refused(fake, query):
    z_start = fake.embed(np.array([[0.0, 0.6]]))[0]  # inside the box
    with build_problem(fake, z_start, query[1], ElastCfg(n_iter=500), planner="elast") as prob:
        dim = fake.latent_dim
        prob.ss.setStateValidityChecker(
            lambda s: not _in_box(fake.positions(np.asarray(s[0:dim], np.float32)[None]))[0])
        status = prob.ss.solve(ob.plannerNonTerminatingCondition())
        assert status == ob.PlannerStatus.INVALID_START


def test_latents_outside_the_bounds_give_an_approximate_plan_that_says_so(fake, query, caplog):
    from elast_ompl import plan_with
    far = fake.calibration.z_high + 5.0
    res = plan_with("elast", fake, query[0], far, ElastCfg(n_iter=500))
    assert res.status.value == "approximate" and "goal latent lies" in res.message
    res = plan_with("elast", fake, far, query[1], ElastCfg(n_iter=500))
    assert not res.exact and "start latent lies" in res.message  # never claimed exact
    assert any("outside the model's latent bounds" in r.message for r in caplog.records)
