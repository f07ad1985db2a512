import numpy as np
import pytest

from elast_ompl.planner.neighbors import RadiusIndex


def pairs(res):
    owner, ids, dist = res
    return sorted(zip(owner.tolist(), ids.tolist())), dist


@pytest.mark.parametrize("proj_dims", [1, 2, 3, 4])
def test_grid_equals_brute_force_while_growing(fake, proj_dims):
    rng = np.random.default_rng(proj_dims)
    # mostly on the fake's 2-D latent plane, some points scattered in all 16 dimensions
    pts = np.vstack([fake.embed(rng.uniform(-1, 1, (1500, 2))),
                     rng.normal(0, 0.3, (200, fake.latent_dim)).astype(np.float32)])
    rng.shuffle(pts)
    r = 0.15
    grid = RadiusIndex(cell=r, proj_dims=proj_dims, min_fit=64)
    brute = RadiusIndex(cell=r, proj_dims=0)
    for n in (10, 70, 150, 400, 1000, 1700):  # crosses refits and incremental inserts
        grid.add(pts, n)
        brute.add(pts, n)
        q = np.vstack([pts[rng.integers(0, n, 30)] + 0.01, rng.normal(0, 0.3, (5, 16))])
        q = q.astype(np.float32)
        (pg, dg), (pb, db) = pairs(grid.query(pts, q, r)), pairs(brute.query(pts, q, r))
        assert pg == pb
        assert np.allclose(np.sort(dg), np.sort(db), atol=1e-6)


def test_query_results_are_sorted_by_owner_and_within_radius(fake):
    rng = np.random.default_rng(0)
    pts = fake.embed(rng.uniform(-1, 1, (500, 2)))
    idx = RadiusIndex(cell=0.2, proj_dims=3)
    idx.add(pts, 500)
    owner, ids, dist = idx.query(pts, pts[:20], 0.2)
    assert np.all(np.diff(owner) >= 0)
    assert np.all(dist <= 0.2)
    assert np.allclose(dist, np.linalg.norm(pts[ids] - pts[:20][owner], axis=1), atol=1e-6)


def test_radius_above_cell_is_refused():
    idx = RadiusIndex(cell=0.1)
    with pytest.raises(ValueError):
        idx.query(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), 0.2)
