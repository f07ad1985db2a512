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


def brute_pairs(pts, q, r):
    d = np.sqrt(np.einsum("ijk,ijk->ij", q[:, None] - pts[None], q[:, None] - pts[None]))
    owner, ids = np.nonzero(d <= r)
    return owner, ids, d


@pytest.mark.parametrize("min_fit", [64, 4096])
def test_query_discard_matches_brute_force_while_growing(fake, min_fit):
    """Dense screen (min_fit 4096) and grid (64): the close rows and the neighbour lists of
    the others, across recentring, refits and the dense-to-grid switch."""
    rng = np.random.default_rng(7)
    pts = np.vstack([fake.embed(rng.uniform(-1, 1, (1500, 2))),
                     rng.normal(0, 0.3, (200, fake.latent_dim)).astype(np.float32)])
    rng.shuffle(pts)
    r, rc = 0.15, 0.05
    idx = RadiusIndex(cell=r, min_fit=min_fit)
    for n in (1, 10, 70, 150, 400, 1000, 1700):
        idx.add(pts, n)
        q = np.vstack([pts[rng.integers(0, n, 40)] + rng.normal(0, 0.03, (40, 16)),
                       rng.normal(0, 0.3, (5, 16))]).astype(np.float32)
        rest, owner, ids, dist = idx.query_discard(pts, q, rc, r)
        o_all, i_all, d_all = idx.query(pts, q, r)
        close = np.zeros(len(q), bool)
        close[o_all[d_all < rc]] = True
        assert np.array_equal(rest, np.flatnonzero(~close))
        keep = ~close[o_all]
        row = np.cumsum(~close) - 1
        assert np.array_equal(owner, row[o_all[keep]])
        assert np.array_equal(ids, i_all[keep]) and np.array_equal(dist, d_all[keep])
        bo, bi, bd = brute_pairs(pts[:n], q, r)
        assert sorted(zip(o_all.tolist(), i_all.tolist())) == sorted(zip(bo.tolist(), bi.tolist()))
        # sorted by (query, point)
        key = owner * len(pts) + ids
        assert np.all(np.diff(key) > 0)


def test_dense_screen_is_exact_at_the_radius_boundary():
    """Points at distances just inside and outside r_close and r (relative 1e-6), far from
    the centre (large norms): the tolerance band must keep every borderline pair."""
    rng = np.random.default_rng(3)
    d, r, rc = 16, 1.0, 0.4
    base = rng.normal(0, 1, d).astype(np.float32) * 30.0
    dirs = rng.normal(0, 1, (400, d))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radii = np.repeat([rc * (1 - 1e-6), rc * (1 + 1e-6), r * (1 - 1e-6), r * (1 + 1e-6)], 100)
    pts = (base + dirs * radii[:, None]).astype(np.float32)
    idx = RadiusIndex(cell=r)
    idx.add(pts, len(pts))
    q = np.repeat(base[None], 3, axis=0)
    o, i, dist = idx.query(pts, q, r)
    diff = pts[None] - q[:, None]
    d2 = np.einsum("ijk,ijk->ij", diff, diff)  # float32, the index's own formula
    bo, bi = np.nonzero(d2 <= r * r)
    assert 0 < bo.size < 3 * len(pts)
    assert np.array_equal(o, bo) and np.array_equal(i, bi)
    rest, *_ = idx.query_discard(pts, q, rc, r)
    assert rest.size == (0 if (np.sqrt(d2) < rc).any() else 3)


def test_chunked_products_give_the_same_answer(fake, monkeypatch):
    """With a multi-threaded BLAS the screen's product is split to single-thread sizes."""
    from elast_ompl.planner import neighbors
    rng = np.random.default_rng(1)
    pts = fake.embed(rng.uniform(-1, 1, (3000, 2)))
    q = pts[rng.integers(0, 3000, 64)] + 0.01
    a = RadiusIndex(cell=0.15)
    a.add(pts, 3000)
    ref = a.query_discard(pts, q, 0.05, 0.15)
    monkeypatch.setattr(neighbors, "_blas_threads", 2)
    out = a.query_discard(pts, q, 0.05, 0.15)
    for x, y in zip(ref, out):
        assert np.array_equal(x, y)
