"""Planar scene geometry shared by the block and arm environments: collision tests,
rasterisation and the configuration-space grid behind the geodesic distances.

Conventions
-----------
- Workspace: the square ``[-H, H]^2`` (``H = half_size``, 2.0 in all block envs). The image
  shows exactly the workspace; the boundary walls lie just outside it.
- Obstacles: an ``(K, 5)`` float array, one row ``(cx, cy, half_w, half_h, theta)`` per
  rectangle (``theta`` in radians, counter-clockwise). Axis-aligned walls have ``theta = 0``.
- The block is an axis-aligned square of half-width ``h`` whose orientation never changes, so
  its configuration space is the plane minus every obstacle dilated by the square (exact
  separating-axis test, no approximation).
- Images: row 0 is the top of the workspace (largest y), column 0 the left (smallest x). Pixel
  ``(r, c)`` shows the scene at its centre ``x = -H + (c + 0.5) s``, ``y = H - (r + 0.5) s``,
  ``s = 2H / size``.
- Grids (``ConfigGrid``): ``mask[i, j]`` is the cell with x index ``i`` and y index ``j``; cell
  centres ``-H + (k + 0.5) res``. To display a grid like an image use ``mask.T[::-1]``. The
  grid's two coordinates need not be a position: PlanarArm's grid is over its joint angles,
  with the arm's own collision test passed as ``free``.
- Discs: an ``(K, 3)`` float array, one row ``(cx, cy, r)`` per disc (PlanarArm's obstacles).
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

logger = logging.getLogger(__name__)

# 16-neighbourhood (king + knight moves): octile paths overestimate Euclidean length by up to
# 8 %, with knight moves by about 3 %.
_OFFSETS = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1),
            (1, 2), (2, 1), (-1, 2), (-2, 1), (1, -2), (2, -1), (-1, -2), (-2, -1)]


def _intermediates(a: int, b: int) -> list[tuple[int, int]]:
    """Cells that the segment between two neighbouring cell centres passes through."""
    sa, sb = int(np.sign(a)), int(np.sign(b))
    if abs(a) + abs(b) == 1:
        return []
    if abs(a) == 1 and abs(b) == 1:
        return [(sa, 0), (0, sb)]  # no corner cutting
    if abs(a) == 1:
        return [(0, sb), (sa, sb)]
    return [(sa, 0), (sa, sb)]


def penetration(points: np.ndarray, obstacles: np.ndarray, block_half: float) -> np.ndarray:
    """Depth by which an axis-aligned square block at each point overlaps the obstacles.

    points: (N, 2); obstacles: (K, 5). Returns (N,) float64: the largest, over obstacles, of
    the smallest separating-axis overlap; positive means the block intersects an obstacle,
    zero or negative means it is free (``-distance`` along the best separating axis).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    obs = np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
    if obs.shape[0] == 0:
        return np.full(pts.shape[0], -np.inf)
    d = pts[:, None, :] - obs[None, :, :2]  # (N, K, 2)
    c, s = np.cos(obs[:, 4]), np.sin(obs[:, 4])
    u = np.stack([c, s], axis=-1)  # (K, 2) rectangle axes
    w = np.stack([-s, c], axis=-1)
    hw, hh = obs[:, 2], obs[:, 3]
    overlaps = []
    for n in (np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]]), u, w):
        n = np.broadcast_to(n, u.shape)
        r_block = block_half * (np.abs(n[:, 0]) + np.abs(n[:, 1]))
        r_rect = hw * np.abs(np.sum(n * u, axis=1)) + hh * np.abs(np.sum(n * w, axis=1))
        overlaps.append(r_block + r_rect - np.abs(np.sum(d * n, axis=-1)))
    return np.min(np.stack(overlaps), axis=0).max(axis=1)


def bounds_violation(points: np.ndarray, half_size: float, block_half: float) -> np.ndarray:
    """How far the block at each point sticks out of the workspace: (N,), <= 0 inside."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.abs(pts).max(axis=1) - (half_size - block_half)


def is_free(points: np.ndarray, obstacles: np.ndarray, half_size: float,
            block_half: float) -> np.ndarray:
    """Whether the block fits at each point (inside the workspace, touching allowed): (N,) bool."""
    return (penetration(points, obstacles, block_half) <= 0.0) & (
        bounds_violation(points, half_size, block_half) <= 0.0)


def segment_is_free(a: np.ndarray, b: np.ndarray, obstacles: np.ndarray, half_size: float,
                    block_half: float, spacing: float = 0.01) -> bool:
    """Whether the block can translate straight from ``a`` to ``b`` (sampled every ``spacing``)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return bool(is_free(a + t * (b - a), obstacles, half_size, block_half).all())


def pixel_centres(half_size: float, size: int) -> tuple[np.ndarray, np.ndarray]:
    """x of each column (size,) and y of each row (size,) at the pixel centres."""
    s = 2.0 * half_size / size
    k = np.arange(size) + 0.5
    return -half_size + k * s, half_size - k * s


def rasterise_obstacles(obstacles: np.ndarray, half_size: float, size: int) -> np.ndarray:
    """Obstacle mask of the image: (size, size) bool, True where a pixel centre is covered."""
    xs, ys = pixel_centres(half_size, size)
    X, Y = np.meshgrid(xs, ys)  # (row, col)
    mask = np.zeros((size, size), dtype=bool)
    for cx, cy, hw, hh, th in np.asarray(obstacles, dtype=np.float64).reshape(-1, 5):
        dx, dy = X - cx, Y - cy
        c, s = np.cos(th), np.sin(th)
        mask |= (np.abs(c * dx + s * dy) <= hw) & (np.abs(-s * dx + c * dy) <= hh)
    return mask


def block_pixel_slices(pos: np.ndarray, block_half: float, half_size: float,
                       size: int) -> tuple[slice, slice]:
    """Rows and columns whose pixel centres lie inside the axis-aligned block at ``pos``."""
    s = 2.0 * half_size / size
    x, y = float(pos[0]), float(pos[1])
    c0 = int(np.ceil((x - block_half + half_size) / s - 0.5))
    c1 = int(np.floor((x + block_half + half_size) / s - 0.5))
    r0 = int(np.ceil((half_size - y - block_half) / s - 0.5))
    r1 = int(np.floor((half_size - y + block_half) / s - 0.5))
    c0, r0 = max(c0, 0), max(r0, 0)
    c1, r1 = min(c1, size - 1), min(r1, size - 1)
    if c1 < c0 or r1 < r0:  # entirely outside the image
        return slice(0, 0), slice(0, 0)
    return slice(r0, r1 + 1), slice(c0, c1 + 1)


def block_coverage(pos: np.ndarray, block_half: float, half_size: float,
                   size: int) -> tuple[slice, slice, np.ndarray]:
    """Anti-aliased footprint of the axis-aligned block at ``pos``: the pixel window it
    touches and, per pixel of it, the fraction of the pixel's area it covers (a camera's
    box filter). Sub-pixel motion changes the image, so the position is recoverable from it
    to a fraction of a pixel, not only to the pixel grid."""
    s = 2.0 * half_size / size
    x0 = (float(pos[0]) - block_half + half_size) / s
    x1 = (float(pos[0]) + block_half + half_size) / s
    y0 = (half_size - float(pos[1]) - block_half) / s
    y1 = (half_size - float(pos[1]) + block_half) / s
    c0, c1 = max(int(np.floor(x0)), 0), min(int(np.ceil(x1)), size)
    r0, r1 = max(int(np.floor(y0)), 0), min(int(np.ceil(y1)), size)
    if c1 <= c0 or r1 <= r0:
        return slice(0, 0), slice(0, 0), np.zeros((0, 0), np.float32)
    cols = np.arange(c0, c1)
    rows = np.arange(r0, r1)
    cx = np.clip(np.minimum(x1, cols + 1) - np.maximum(x0, cols), 0.0, 1.0)
    cy = np.clip(np.minimum(y1, rows + 1) - np.maximum(y0, rows), 0.0, 1.0)
    return slice(r0, r1), slice(c0, c1), (cy[:, None] * cx[None, :]).astype(np.float32)


def segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point to each segment: points (N, 2), segment ends a, b (M, 2) ->
    (N, M) float64."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
    ab = np.asarray(b, dtype=np.float64).reshape(-1, 2) - a
    # component-wise: reductions over a trailing axis of 2 are several times slower
    dx = pts[:, :1] - a[:, 0]
    dy = pts[:, 1:] - a[:, 1]
    t = np.clip((dx * ab[:, 0] + dy * ab[:, 1]) / np.maximum(np.sum(ab * ab, axis=1), 1e-300),
                0.0, 1.0)
    return np.hypot(dx - t * ab[:, 0], dy - t * ab[:, 1])


def rect_signed_distance(points: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """Signed distance from each point to each rectangle: points (N, 2), obstacles (K, 5) ->
    (N, K) float64, negative inside (minus the depth to the nearest edge)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
    obs = np.asarray(obstacles, dtype=np.float64).reshape(1, -1, 5)
    d = pts - obs[..., :2]
    c, s = np.cos(obs[..., 4]), np.sin(obs[..., 4])
    local = np.stack([np.abs(c * d[..., 0] + s * d[..., 1]) - obs[..., 2],
                      np.abs(-s * d[..., 0] + c * d[..., 1]) - obs[..., 3]], axis=-1)
    outside = np.linalg.norm(np.maximum(local, 0.0), axis=-1)
    return outside + np.minimum(local.max(axis=-1), 0.0)


def rasterise_discs(discs: np.ndarray, half_size: float, size: int) -> np.ndarray:
    """Disc mask of the image: (size, size) bool, True where a pixel centre is covered."""
    xs, ys = pixel_centres(half_size, size)
    X, Y = np.meshgrid(xs, ys)  # (row, col)
    mask = np.zeros((size, size), dtype=bool)
    for cx, cy, r in np.asarray(discs, dtype=np.float64).reshape(-1, 3):
        mask |= (X - cx) ** 2 + (Y - cy) ** 2 <= r * r
    return mask


def capsule_distances(a: np.ndarray, b: np.ndarray, radius: float, half_size: float,
                      size: int) -> tuple[slice, slice, np.ndarray]:
    """Distances from the pixel centres around the capsule of radius ``radius`` round the
    segment a-b (both (2,)) to the segment: the pixel window (rows, cols) that holds every
    pixel the capsule touches, and (h, w) float64 distances over it (the capsule covers the
    pixel centres where they are <= radius)."""
    s = 2.0 * half_size / size
    a = np.asarray(a, dtype=np.float64).reshape(2)
    b = np.asarray(b, dtype=np.float64).reshape(2)
    lo, hi = np.minimum(a, b) - radius - s, np.maximum(a, b) + radius + s
    c0 = max(int(np.floor((lo[0] + half_size) / s)), 0)
    c1 = min(int(np.ceil((hi[0] + half_size) / s)), size)
    r0 = max(int(np.floor((half_size - hi[1]) / s)), 0)
    r1 = min(int(np.ceil((half_size - lo[1]) / s)), size)
    if c1 <= c0 or r1 <= r0:
        return slice(0, 0), slice(0, 0), np.zeros((0, 0))
    xs = -half_size + (np.arange(c0, c1) + 0.5) * s
    ys = half_size - (np.arange(r0, r1) + 0.5) * s
    px = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)  # row-major
    d = segment_distances(px, a[None], b[None])[:, 0].reshape(r1 - r0, c1 - c0)
    return slice(r0, r1), slice(c0, c1), d


def capsule_coverage(a: np.ndarray, b: np.ndarray, radius: float, half_size: float,
                     size: int) -> tuple[slice, slice, np.ndarray]:
    """Anti-aliased footprint of the 2-D capsule (the points within ``radius`` of the segment
    a-b, both (2,)): the pixel window it touches and, per pixel of it, the covered fraction
    (h, w) float32, approximated from the distance d of the pixel centre to the segment as
    ``clip(0.5 + (radius - d) / s, 0, 1)`` (s: the pixel side), exact for a straight edge
    along the rows or columns. A disc is the capsule with a == b."""
    rows, cols, d = capsule_distances(a, b, radius, half_size, size)
    s = 2.0 * half_size / size
    return rows, cols, np.clip(0.5 + (radius - d) / s, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class OneWay:
    """A region whose flow forbids motion against ``direction`` (the BlockAsym stream).

    ``box`` is ``(xmin, xmax, ymin, ymax)`` for the block's centre; ``direction`` a unit (2,)
    vector of the flow.
    """

    box: tuple[float, float, float, float]
    direction: tuple[float, float]

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) -> (N,) bool: the block centre lies in the region."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        x0, x1, y0, y1 = self.box
        return (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)


class ConfigGrid:
    """Occupancy grid of the block's configuration space for one obstacle layout, with exact
    shortest paths on it.

    A cell is free when the block centred at the cell centre fits (exact test), or, with
    ``free`` given, when ``free`` says so (``obstacles`` and ``block_half`` then unused). Edges join
    free cells in a 16-neighbourhood whose connecting segment crosses only free cells; edge
    cost is the Euclidean length. A ``OneWay`` region removes every edge that leaves a cell in
    the region with a component against the flow, so distances become directed.

    Distances are exact on the graph; against the continuous shortest path they are accurate
    to about 3 % plus one cell (``res``) at each end. Distance fields are cached per target
    cell (``cache_size`` of them, about 200 kB each at 128 cells).
    """

    def __init__(self, obstacles: np.ndarray, half_size: float, block_half: float,
                 cells: int = 128, one_way: OneWay | None = None, cache_size: int = 128,
                 free: Callable[[np.ndarray], np.ndarray] | None = None):
        self.half_size = float(half_size)
        self.block_half = float(block_half)
        self.cells = int(cells)
        self.res = 2.0 * half_size / cells
        self.one_way = one_way
        self.obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
        self.centres = -half_size + (np.arange(cells) + 0.5) * self.res  # (G,)
        X, Y = np.meshgrid(self.centres, self.centres, indexing="ij")
        self._points = np.stack([X.ravel(), Y.ravel()], axis=1)  # (G*G, 2), flat = i*G + j
        ok = (free(self._points) if free is not None
              else is_free(self._points, self.obstacles, half_size, block_half))
        self.mask = np.asarray(ok, dtype=bool).reshape(cells, cells)  # (G, G) bool
        labels, n = ndimage.label(self.mask, structure=np.ones((3, 3), dtype=bool))
        if n == 0:
            raise ValueError("the obstacle layout leaves no free space for the block")
        counts = np.bincount(labels.ravel())[1:]
        self.n_components = int(n)
        self.main_component = labels == (int(np.argmax(counts)) + 1)  # (G, G) bool
        self.main_fraction = float(counts.max() / counts.sum())
        # nearest free cell of every cell, for snapping positions that lie on a boundary
        self._nearest = ndimage.distance_transform_edt(
            ~self.mask, return_distances=False, return_indices=True)  # (2, G, G)
        self._graph_t: sp.csr_matrix | None = None
        self._fields: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._cache_size = int(cache_size)

    # -- cells --------------------------------------------------------------------------
    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """Flat index (N,) int64 of the nearest free cell to each point (N, 2)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ij = np.clip(np.floor((p + self.half_size) / self.res).astype(np.int64), 0,
                     self.cells - 1)
        i = self._nearest[0][ij[:, 0], ij[:, 1]]
        j = self._nearest[1][ij[:, 0], ij[:, 1]]
        return i.astype(np.int64) * self.cells + j

    def cell_centre(self, flat: np.ndarray) -> np.ndarray:
        """Centres (N, 2) of flat cell indices (N,)."""
        return self._points[np.asarray(flat, dtype=np.int64)]

    def coarse_mask(self, cells: int) -> np.ndarray:
        """Free mask on a coarser grid of ``cells`` per side: a coarse cell is free when any of
        its fine cells is. (cells, cells) bool."""
        if self.cells % cells:
            raise ValueError(f"{cells} cells per side does not divide the {self.cells}-cell grid")
        k = self.cells // cells
        return self.mask.reshape(cells, k, cells, k).any(axis=(1, 3))

    # -- graph --------------------------------------------------------------------------
    def _build_graph(self) -> sp.csr_matrix:
        G = self.cells
        ii, jj = np.meshgrid(np.arange(G), np.arange(G), indexing="ij")
        free = self.mask
        in_flow = (self.one_way.contains(self._points).reshape(G, G)
                   if self.one_way is not None else None)
        src, dst, wgt = [], [], []
        for a, b in _OFFSETS:
            i2, j2 = ii + a, jj + b
            ok = (i2 >= 0) & (i2 < G) & (j2 >= 0) & (j2 < G)
            ok &= free
            ok[ok] &= free[i2[ok], j2[ok]]
            for ca, cb in _intermediates(a, b):
                i3, j3 = ii + ca, jj + cb
                ok[ok] &= free[i3[ok], j3[ok]]
            if in_flow is not None and (a * self.one_way.direction[0]
                                        + b * self.one_way.direction[1]) < 0:
                ok &= ~in_flow
            src.append(ii[ok] * G + jj[ok])
            dst.append(i2[ok] * G + j2[ok])
            wgt.append(np.full(int(ok.sum()), self.res * np.hypot(a, b)))
        n = G * G
        graph = sp.csr_matrix(
            (np.concatenate(wgt), (np.concatenate(src), np.concatenate(dst))), shape=(n, n))
        return graph.T.tocsr()  # edges reversed: one Dijkstra from q gives d(x -> q) for all x

    @property
    def graph_t(self) -> sp.csr_matrix:
        if self._graph_t is None:
            self._graph_t = self._build_graph()
        return self._graph_t

    def field_to(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance of every cell to the target point, and the next cell on a shortest path.

        target: (2,). Returns (G*G,) float64 distances (inf where unreachable) and (G*G,)
        int32 next-hop flat indices (-9999 at the target and where unreachable).
        """
        q = int(self.cell_of(target)[0])
        if q in self._fields:
            self._fields.move_to_end(q)
            return self._fields[q]
        dist, nxt = dijkstra(self.graph_t, directed=True, indices=q, return_predecessors=True)
        self._fields[q] = (dist, nxt)
        if len(self._fields) > self._cache_size:
            self._fields.popitem(last=False)
        return dist, nxt

    def distances(self, P: np.ndarray, Q: np.ndarray, chunk: int = 64) -> np.ndarray:
        """Shortest-path lengths from each P[n] to Q[n]: P, Q (N, 2) -> (N,) float64.

        One Dijkstra per unique target cell (batched ``chunk`` at a time, about 2.5 ms each at
        128 cells); unreachable pairs are inf. Never below the Euclidean distance.
        """
        P = np.asarray(P, dtype=np.float64).reshape(-1, 2)
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, 2)
        if P.shape != Q.shape:
            raise ValueError(f"P {P.shape} and Q {Q.shape} must have the same shape")
        pc, qc = self.cell_of(P), self.cell_of(Q)
        out = np.empty(P.shape[0])
        uniq, inv = np.unique(qc, return_inverse=True)
        todo = [k for k, q in enumerate(uniq) if int(q) not in self._fields]
        rows: dict[int, np.ndarray] = {k: self._fields[int(uniq[k])][0]
                                       for k in range(len(uniq)) if int(uniq[k]) in self._fields}
        for s in range(0, len(todo), chunk):
            ks = todo[s:s + chunk]
            d = dijkstra(self.graph_t, directed=True, indices=uniq[ks])
            for r, k in enumerate(ks):
                rows[k] = d[r]
        for k in range(len(uniq)):
            sel = inv == k
            out[sel] = rows[k][pc[sel]]
        return np.maximum(out, np.linalg.norm(P - Q, axis=1))

    def waypoint(self, p: np.ndarray, q: np.ndarray, lookahead: float) -> np.ndarray:
        """The point about ``lookahead`` along a shortest path from p to q (q itself when the
        remaining path is shorter). p, q: (2,) -> (2,) float64."""
        dist, nxt = self.field_to(q)
        c = int(self.cell_of(p)[0])
        if not np.isfinite(dist[c]) or dist[c] <= lookahead:
            return np.asarray(q, dtype=np.float64).copy()
        start = dist[c]
        while nxt[c] >= 0 and start - dist[c] < lookahead:
            c = int(nxt[c])
        return self._points[c].copy()
