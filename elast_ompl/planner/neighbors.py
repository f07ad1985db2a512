"""Fixed-radius neighbour queries over the tree's latents.

Two regimes, chosen by the number of indexed points N:

* N < ``min_fit`` (default 4096): a dense, matrix-product screen. Each point p is stored
  centred (on the points' mean, re-chosen whenever their number has doubled) and augmented
  as a column [p, -|p|^2 / 2], so one float32 product ``[q, 1] @ P`` gives q.p - |p|^2/2
  for every (query, point) pair and |q - p|^2 = |q|^2 - 2 (q.p - |p|^2/2). A tolerance
  band (``_TOL`` relative to |q|^2 + max |p|^2, far above float32 round-off) makes the
  screen a superset: candidates within the radius plus the band are then measured exactly
  (float32 differences, the same formula as the grid). For ``query_discard`` a query
  whose screened distance is below r_close minus the band is certainly within r_close of a
  point and needs no exact work at all; only the others (few in ELAST: most candidates
  are discarded) get exact neighbour lists. Cost: one (Q, D+1) x (D+1, N) product and its
  row maxima; no Python per point, no index maintenance beyond writing the new columns. It
  beats the grid's per-query setup (tens of numpy calls) on the trees ELAST grows (their
  sizes, and what each part costs: docs/SPEED.md, "Where the time goes").
* N >= ``min_fit``: a hash grid (cell = r_neigh) on a projection onto the tree's principal
  axes, refitted whenever the tree has doubled since the last fit; P counts the axes along
  which the tree spans at least 3 cells (at least 2, at most ``index_dims``). An orthonormal
  projection is a contraction, so every point within r of a query lies in the 3**P grid
  cells (cell side >= r) around the query's cell: the grid yields a superset, and exact
  latent distances then filter it. The cells are packed into sorted int64 keys with the
  last axis in the low bits, so the 3 cells adjacent along it form one contiguous key range:
  a query costs 3**(P-1) binary searches, all vectorised over the queries. An insertion
  batch is an O(N) memmove into the sorted arrays; a refit is O(N log N), O(log N) times.

Both regimes return the same pairs (exact distances, the same float32 formula), sorted by
(query, point index). BLAS: the dense product is split into pieces of at most
``_BLAS_SINGLE_MNK`` multiply-adds, OpenBLAS's single-thread size, unless BLAS is known to
run one thread (a threaded sgemm of these sizes on a busy machine is far slower: docs/SPEED.md).
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["RadiusIndex"]

# OpenBLAS runs a gemm of m*n*k <= 65536 * GEMM_MULTITHREAD_THRESHOLD (4) on one thread.
_BLAS_SINGLE_MNK = 262144
# Relative tolerance of the dense screen: float32 products of D + 1 terms err by at most
# about (D + 1) * 1.2e-7 of |q|^2 + |p|^2; 3e-5 (or 5e-7 (D + 1) for D > 59) is a margin
# of 4x or more above that.
_TOL = 3e-5
_blas_threads: int | None = None


def _blas_is_single_threaded() -> bool:
    """True if numpy's BLAS is known to run one thread (checked once per process)."""
    global _blas_threads
    if _blas_threads is None:
        n = None
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            v = os.environ.get(var)
            if v is not None:
                try:
                    n = int(v)
                except ValueError:
                    pass
                break
        if n is None:
            try:
                from threadpoolctl import threadpool_info
                n = max((int(i.get("num_threads") or 1) for i in threadpool_info()
                         if i.get("user_api") == "blas"), default=1)
            except Exception:  # noqa: BLE001 - unknown: assume several threads
                n = 2
        _blas_threads = n
    return _blas_threads <= 1


_E = np.zeros(0, np.int64)
_EF = np.zeros(0, np.float32)


def nonzero2(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mask.nonzero()`` of a C-contiguous 2-D mask (the same pairs, in the same row-major
    order; flat nonzero and divmod are several times faster than 2-D nonzero)."""
    return np.divmod(mask.ravel().nonzero()[0], mask.shape[1])

try:  # np.einsum without its Python dispatch (the same C routine, the same results)
    from numpy._core.multiarray import c_einsum as c_einsum
except ImportError:  # numpy < 2
    try:
        from numpy.core.multiarray import c_einsum as c_einsum
    except ImportError:
        c_einsum = np.einsum


class RadiusIndex:
    """Radius queries over points that are only ever appended.

    Args:
        cell: grid cell side; queries must use r <= cell.
        proj_dims: the most grid dimensions P (chosen at each fit), 0 for the dense screen
            at every size.
        min_fit: number of points from which the grid replaces the dense screen.
        seed: for the subsample used to fit the projection.
    """

    def __init__(self, cell: float, proj_dims: int = 4, min_fit: int = 4096, seed: int = 0):
        self.cell = float(cell)
        self.proj_dims = int(proj_dims)
        self.min_fit = int(min_fit)
        self.n = 0
        self._rng = np.random.default_rng(seed)
        # dense screen
        self._centre: np.ndarray | None = None
        self._centred_n = 0  # number of points when the centre was last chosen
        # columns [p - centre, -|p - centre|^2 / 2] (transposed: a faster product)
        self._aug = np.zeros((1, 0), np.float32)
        self._max_sq = 0.0  # max |p - centre|^2
        self._qa = np.zeros((0, 1), np.float32)  # query buffer [q - centre, 1]
        self._offs_key: tuple[int, int] = (0, 0)
        self._offs_val = _E
        # grid
        self._fitted_n = 0  # number of points when the projection was last fitted
        self._w: np.ndarray | None = None  # (D, P) projection, None while dense
        self._keys = np.zeros(0, np.int64)  # sorted cell keys of the indexed points
        self._ids = np.zeros(0, np.int64)  # point index of each key
        self._proj = np.zeros((0, 1), np.float32)  # projected points
        self._selectivity = 1.0  # running fraction of grid candidates that are neighbours
        self._set_dims(max(self.proj_dims, 1))

    def _set_dims(self, p: int) -> None:
        self.dims = p  # the grid's dimension now (<= proj_dims, chosen at each fit)
        self._bits = 63 // p
        self._maxc = (1 << self._bits) - 1
        self._off = 1 << (self._bits - 1)
        # offsets of the 3**(P-1) cell columns around a cell (the last axis is a key range)
        self._offs = (np.stack(np.meshgrid(*([np.array([-1, 0, 1])] * (p - 1)), indexing="ij"),
                               axis=-1).reshape(-1, p - 1).astype(np.int64)
                      if p > 1 else np.zeros((1, 0), np.int64))

    @property
    def uses_grid(self) -> bool:
        return self._w is not None

    # --- building ---------------------------------------------------------------------
    def add(self, points: np.ndarray, n_total: int) -> None:
        """Index points ``self.n .. n_total-1`` of ``points`` (the tree's state array)."""
        if n_total <= self.n:
            return
        if self._w is None and (self.proj_dims == 0 or n_total < self.min_fit):
            self._add_dense(points, n_total)
        elif self._w is None or n_total >= 2 * self._fitted_n:
            self._fit(points[:n_total])
            self._aug = np.zeros((1, 0), np.float32)  # the dense screen is not used again
        else:
            self._add_grid(points, n_total)
        self.n = n_total

    def _add_dense(self, points: np.ndarray, n_total: int) -> None:
        d = points.shape[1]
        if self._centre is None or (n_total >= 64 and n_total >= 2 * self._centred_n):
            # (re)centre on the points' mean when their number has doubled: smaller norms,
            # a narrower tolerance band (the results do not depend on the centre)
            self._centre = points[:n_total].mean(axis=0).astype(np.float32)
            self._centred_n = n_total
            self._max_sq = 0.0
            lo = 0
        else:
            lo = self.n
        if n_total > self._aug.shape[1]:
            grown = np.zeros((d + 1, max(2 * self._aug.shape[1], n_total, 64)), np.float32)
            grown[:, :lo] = self._aug[:, :lo]
            self._aug = grown
        pc = points[lo:n_total] - self._centre
        self._aug[:d, lo:n_total] = pc.T
        sq = c_einsum("ij,ij->i", pc, pc)
        np.multiply(sq, -0.5, out=self._aug[d, lo:n_total])
        m = float(sq.max())
        if m > self._max_sq:
            self._max_sq = m

    def _add_grid(self, points: np.ndarray, n_total: int) -> None:
        proj = self._project(points[self.n:n_total])
        if n_total > self._proj.shape[0]:
            grown = np.zeros((max(2 * self._proj.shape[0], n_total), self._proj.shape[1]),
                             np.float32)
            grown[: self.n] = self._proj[: self.n]
            self._proj = grown
        self._proj[self.n:n_total] = proj
        new_keys = self._pack(self._cells_of(proj))
        order = np.argsort(new_keys, kind="stable")
        new_keys = new_keys[order]
        # merge the sorted new keys in (np.insert without its Python overhead)
        k = new_keys.size
        dest = np.searchsorted(self._keys, new_keys, side="right") + np.arange(k)
        old = np.ones(self._keys.size + k, bool)
        old[dest] = False
        keys = np.empty(old.size, np.int64)
        ids = np.empty(old.size, np.int64)
        keys[old], keys[dest] = self._keys, new_keys
        ids[old], ids[dest] = self._ids, np.arange(self.n, n_total)[order]
        self._keys, self._ids = keys, ids

    def _fit(self, pts: np.ndarray) -> None:
        n, d = pts.shape
        sample = pts if n <= 4096 else pts[self._rng.choice(n, 4096, replace=False)]
        centred = sample.astype(np.float64) - sample.mean(axis=0)
        # principal axes: the most spread directions give the most selective grid
        _, sv, vt = np.linalg.svd(centred, full_matrices=False)
        # an axis pays only if the tree spans several cells along it: keep the axes whose
        # extent (4 standard deviations) covers at least 3 cells, at least 2 and at most
        # proj_dims. A 2-D latent manifold gets a 2-D grid (3 key ranges a query), a tree
        # spread over more dimensions more axes (fewer false candidates).
        extent_cells = 4.0 * sv / np.sqrt(max(sample.shape[0] - 1, 1)) / self.cell
        p = int(min(self.proj_dims, d, max(2, int(np.count_nonzero(extent_cells >= 3.0)))))
        self._set_dims(p)
        self._w = np.ascontiguousarray(vt[:p].T.astype(np.float32))  # (D, P)
        proj = self._project(pts)
        self._proj = np.zeros((2 * n, p), np.float32)
        self._proj[:n] = proj
        keys = self._pack(self._cells_of(proj))
        order = np.argsort(keys, kind="stable")
        self._keys, self._ids = keys[order], order.astype(np.int64)
        self._fitted_n = n

    def _project(self, pts: np.ndarray) -> np.ndarray:
        # einsum, not BLAS: a multi-threaded sgemm on a busy machine is far slower (docs/SPEED.md)
        return np.einsum("ij,jk->ik", pts, self._w)

    def _cells_of(self, proj: np.ndarray) -> np.ndarray:
        # clipped to [1, maxc - 1] so that a query's neighbour cells (+-1) always exist;
        # clipping is a contraction too, so the superset property survives it
        c = np.floor(proj * (1.0 / self.cell)).astype(np.int64) + self._off
        return np.clip(c, 1, self._maxc - 1, out=c)

    def _pack(self, cells: np.ndarray) -> np.ndarray:
        key = np.zeros(cells.shape[:-1], np.int64)
        for j in range(cells.shape[-1]):
            key = (key << self._bits) | cells[..., j]
        return key

    # --- querying ---------------------------------------------------------------------
    def query(self, points: np.ndarray, q: np.ndarray, r: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All indexed points within distance r of each query.

        Args:
            points: the tree's state array (rows 0..n-1 indexed).
            q: (Q, D) queries; r: radius, at most ``cell``.

        Returns:
            owner (E,) int64 query row, ids (E,) int64 point index, dist (E,) float32;
            sorted by owner, then by point index.
        """
        self._check_radius(r)
        if q.shape[0] == 0 or self.n == 0:
            return _E, _E, _EF
        if self._w is None:
            return self._dense(points, q, r)
        owner, ids, dist = self._grid(points, q, r)
        return self._sorted(owner, ids, dist)

    def query_discard(self, points: np.ndarray, q: np.ndarray, r_close: float, r: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The queries with no point within r_close, and their neighbours within r.

        Args:
            points, q, r: as in ``query``; r_close <= r.

        Returns:
            rest (R,) int64: the rows of q with no point at distance < r_close (float32
                distances, as ``query`` returns them), ascending; owner (E,) int64 index
                into ``rest``, ids, dist: ``query``'s pairs within r of those rows, sorted
                by owner, then by point index.
        """
        self._check_radius(r)
        nq = q.shape[0]
        if nq == 0 or self.n == 0:
            return np.arange(nq), _E, _E, _EF
        if self._w is None:
            return self._dense_discard(points, q, r_close, r)
        owner, ids, dist = self._grid(points, q, r)
        close = np.zeros(nq, bool)
        close[owner[dist < r_close]] = True
        keep = ~close
        m = keep[owner]
        row = np.cumsum(keep) - 1
        owner, ids, dist = self._sorted(row[owner[m]], ids[m], dist[m])
        return keep.nonzero()[0], owner, ids, dist

    def _check_radius(self, r: float) -> None:
        if r > self.cell * (1 + 1e-9):
            raise ValueError(f"radius {r} exceeds the grid cell {self.cell}")

    @staticmethod
    def _sorted(owner, ids, dist):
        if owner.size > 1:
            order = np.lexsort((ids, owner))
            return owner[order], ids[order], dist[order]
        return owner, ids, dist

    def _gram(self, qa: np.ndarray) -> np.ndarray:
        """(Q, D+1) augmented queries -> (Q, N) float32 q.p - |p|^2 / 2 (centred)."""
        aug = self._aug[:, : self.n]
        nq, k = qa.shape
        if nq * self.n * k <= _BLAS_SINGLE_MNK or _blas_is_single_threaded():
            return qa @ aug
        g = np.empty((nq, self.n), np.float32)
        step = max(1, _BLAS_SINGLE_MNK // (nq * k))
        for s in range(0, self.n, step):
            g[:, s:s + step] = qa @ aug[:, s:s + step]
        return g

    def _screen(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(half |q - c|^2 (Q,), g (Q, N), tol): |q - p|^2 = 2 (half - g) up to +- tol."""
        nq, d = q.shape
        if nq > self._qa.shape[0] or self._qa.shape[1] != d + 1:
            self._qa = np.ones((max(nq, 64), d + 1), np.float32)
        qa = self._qa[:nq]
        qc = np.subtract(q, self._centre, out=qa[:, :d])
        sq = c_einsum("ij,ij->i", qc, qc)
        n = self.n
        if nq * n * (d + 1) <= _BLAS_SINGLE_MNK or _blas_is_single_threaded():
            g = qa @ self._aug[:, :n]
        else:
            g = self._gram(qa)
        # float32 products of D + 1 terms err by about (D + 1) * 1.2e-7 of |q|^2 + |p|^2
        tol = (float(sq.max()) + self._max_sq) * max(_TOL, 5e-7 * (d + 1))
        return sq * 0.5, g, tol

    def _row_offsets(self, nq: int, n: int) -> np.ndarray:
        """(nq,) row starts i * n of a flattened (nq, n) array."""
        if self._offs_key != (nq, n):
            self._offs_val = np.arange(nq, dtype=np.int64) * n
            self._offs_key = (nq, n)
        return self._offs_val

    def _exact(self, points: np.ndarray, q: np.ndarray, o: np.ndarray, ids: np.ndarray,
               r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact float32 distances of candidate pairs (q[o], points[ids]); those <= r."""
        diff = points.take(ids, 0) - q.take(o, 0)
        d2 = c_einsum("ij,ij->i", diff, diff)
        keep = (d2 <= r * r).nonzero()[0]
        return o.take(keep), ids.take(keep), np.sqrt(d2.take(keep))

    def _dense(self, points: np.ndarray, q: np.ndarray, r: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        half, g, tol = self._screen(q)
        # candidates: |q - p|^2 <= r^2 + tol
        o, ids = nonzero2(g >= (half - 0.5 * (r * r + tol))[:, None])
        return self._exact(points, q, o, ids, r)

    def _dense_discard(self, points: np.ndarray, q: np.ndarray, r_close: float, r: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        # ELAST's hot path, written out: about 25 numpy calls for a batch
        half, g, tol = self._screen(q)
        nq, n = g.shape
        # a query is certainly within r_close of a point if |q - p|^2 < r_close^2 - tol
        # for some p; the others are the rest (row maxima: argmax and a gather beat
        # max(axis=1), which handles NaN)
        g_max = g.ravel().take(g.argmax(axis=1) + self._row_offsets(nq, n))
        rest = (g_max <= half + 0.5 * (tol - r_close * r_close)).nonzero()[0]
        if rest.size == 0:
            return rest, _E, _E, _EF
        if rest.size < nq:
            g, half, q = g.take(rest, 0), half.take(rest), q.take(rest, 0)
        # candidates: |q - p|^2 <= r^2 + tol; then exact float32 distances
        o, ids = nonzero2(g >= (half - 0.5 * (r * r + tol))[:, None])
        diff = points.take(ids, 0) - q.take(o, 0)
        d2 = c_einsum("ij,ij->i", diff, diff)
        keep = (d2 <= r * r).nonzero()[0]
        o, ids, dist = o.take(keep), ids.take(keep), np.sqrt(d2.take(keep))
        near = dist < r_close  # in the tolerance band, and within r_close after all
        if np.count_nonzero(near):
            bad = np.zeros(rest.size, bool)
            bad[o[near]] = True
            good = ~bad
            m = good.take(o)
            o = (np.cumsum(good) - 1).take(o[m])
            rest, ids, dist = rest[good], ids[m], dist[m]
        return rest, o, ids, dist

    def _grid(self, points: np.ndarray, q: np.ndarray, r: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        qp = self._project(q)
        owner, ids = self._grid_candidates(qp)
        n_cand = owner.size
        if self._selectivity < 0.3:
            # many false candidates (a high-dimensional tree): the projection is a
            # contraction, so filter on projected distances first (P floats a candidate)
            dp = self._proj[ids] - qp[owner]
            m = np.einsum("ij,ij->i", dp, dp) <= r * r * (1 + 1e-5) + 1e-12
            owner, ids = owner[m], ids[m]
        diff = points[ids] - q[owner]
        d2 = c_einsum("ij,ij->i", diff, diff)
        keep = np.flatnonzero(d2 <= r * r)
        if n_cand:
            self._selectivity = 0.8 * self._selectivity + 0.2 * keep.size / n_cand
        return owner[keep], ids[keep], np.sqrt(d2[keep])

    def _grid_candidates(self, qp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cells = self._cells_of(qp)  # (Q, P)
        p = cells.shape[1]
        if p > 1:
            base = self._pack(cells[:, None, : p - 1] + self._offs[None]) << self._bits
        else:
            base = np.zeros((qp.shape[0], 1), np.int64)
        last = cells[:, p - 1: p]
        start = np.searchsorted(self._keys, (base + (last - 1)).ravel(), side="left")
        stop = np.searchsorted(self._keys, (base + (last + 1)).ravel(), side="right")
        counts = stop - start
        total = int(counts.sum())
        if total == 0:
            return _E, _E
        owner = np.repeat(np.arange(qp.shape[0]), counts.reshape(base.shape).sum(axis=1))
        pos = np.arange(total) + np.repeat(start - (np.cumsum(counts) - counts), counts)
        return owner, self._ids[pos]
