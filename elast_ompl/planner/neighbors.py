"""Fixed-radius neighbour queries over the tree's latents: a hash grid on a projection.

Points are projected onto P orthonormal axes: the tree's principal axes, refitted whenever
the tree has doubled since the last fit; P counts the axes along which the tree spans at
least 3 cells (at least 2, at most ``index_dims``). An orthonormal projection
is a contraction, so every point within r of a query lies in the 3**P grid cells (cell
side >= r) around the query's cell: the grid yields a superset, and exact latent distances
then filter it. The cells are packed into sorted int64 keys with the last axis in the low
bits, so the 3 cells adjacent along it form one contiguous key range: a query costs
3**(P-1) binary searches, all vectorised over the queries.

Cost: a query batch is O(Q * (3**(P-1) log N + candidates)); an insertion batch is an
O(N) memmove into the sorted arrays (cheap: contiguous); a refit is O(N log N) and happens
O(log N) times. Below ``min_fit`` points everything is brute force.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RadiusIndex"]


class RadiusIndex:
    """Radius queries over points that are only ever appended.

    Args:
        cell: grid cell side; queries must use r <= cell.
        proj_dims: the most grid dimensions P (chosen at each fit), 0 for brute force.
        min_fit: number of points below which queries are brute force.
        seed: for the subsample used to fit the projection.
    """

    def __init__(self, cell: float, proj_dims: int = 4, min_fit: int = 128, seed: int = 0):
        self.cell = float(cell)
        self.proj_dims = int(proj_dims)
        self.min_fit = int(min_fit)
        self.n = 0
        self._rng = np.random.default_rng(seed)
        self._fitted_n = 0  # number of points when the projection was last fitted
        self._w: np.ndarray | None = None  # (P, D) projection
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

    # --- building ---------------------------------------------------------------------
    def add(self, points: np.ndarray, n_total: int) -> None:
        """Index points ``self.n .. n_total-1`` of ``points`` (the tree's state array)."""
        if n_total <= self.n:
            return
        if self.proj_dims == 0 or n_total < self.min_fit:
            self.n = n_total
            return
        if self._w is None or n_total >= 2 * self._fitted_n:
            self._fit(points[:n_total])
        else:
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
        self.n = n_total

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
        # einsum, not BLAS: a multi-threaded sgemm on a busy 2-core machine costs 100x more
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
            sorted by owner.
        """
        if r > self.cell * (1 + 1e-9):
            raise ValueError(f"radius {r} exceeds the grid cell {self.cell}")
        nq = q.shape[0]
        if nq == 0 or self.n == 0:
            e = np.zeros(0, np.int64)
            return e, e, np.zeros(0, np.float32)
        if self._w is None:
            return self._brute(points[: self.n], q, r, np.arange(self.n))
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
        d2 = np.einsum("ij,ij->i", diff, diff)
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
            e = np.zeros(0, np.int64)
            return e, e
        owner = np.repeat(np.arange(qp.shape[0]), counts.reshape(base.shape).sum(axis=1))
        pos = np.arange(total) + np.repeat(start - (np.cumsum(counts) - counts), counts)
        return owner, self._ids[pos]

    @staticmethod
    def _brute(pts: np.ndarray, q: np.ndarray, r: float, ids: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if q.shape[0] * pts.shape[0] <= 65536:
            diff = q[:, None, :] - pts[None, :, :]
            d2 = np.einsum("ijk,ijk->ij", diff, diff)
            owner, col = np.nonzero(d2 <= r * r)
            dist = np.sqrt(d2[owner, col])
            return owner.astype(np.int64), ids[col].astype(np.int64), dist.astype(np.float32)
        # expanded |q - p|^2 in float64 (float32 loses too much for far-off latents), with
        # c_einsum rather than BLAS (see _project); survivors are recomputed exactly
        q64, p64 = q.astype(np.float64), pts.astype(np.float64)
        d2 = (np.einsum("ij,ij->i", q64, q64)[:, None] + np.einsum("ij,ij->i", p64, p64)[None]
              - 2.0 * np.einsum("ik,jk->ij", q64, p64))
        owner, col = np.nonzero(d2 <= r * r * (1 + 1e-6) + 1e-9)
        diff = pts[col] - q[owner]
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        keep = dist <= r
        return owner[keep].astype(np.int64), ids[col[keep]].astype(np.int64), dist[keep]
