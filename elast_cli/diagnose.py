"""`elast diagnose`: measured quality of a trained model on fresh held-out trajectories.

Every figure is computed from data the model never saw (a new collection seed). The true
distance the latent figures are ranked against is the environment's geodesic where it has
one (``geodesic_distances``: the block tasks and the arms) and its state distance otherwise
(``state_distances``: Metaworld's hand and object positions, the cable's segment centres);
the wall-shortcut figures need a geodesic and are NaN without one.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path
from scipy.stats import spearmanr
from sklearn.metrics import roc_auc_score
from sklearn.neighbors import NearestNeighbors

from elast_ompl.protocols import R_NEIGH_SCALE

__all__ = ["DiagnoseResult", "diagnose", "latent_position_spearman"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DiagnoseResult:
    env_id: str
    encoder_kind: str
    n_transitions: int
    tau_t: float
    retrieval_top1: float
    latent_position_spearman: float
    graph_geodesic_spearman: float
    graph_pairs: int
    dynamics_rel_error: float
    density_auc: float
    false_rejection: float
    wall_shortcut_rejection: float
    wall_shortcut_pairs: int
    same_side_rejection: float
    same_side_pairs: int
    #: the same test for pairs within 3 r_neigh: a stress test of psi where the latent
    #: alone no longer separates the two sides of a wall
    wall_shortcut_rejection_3r: float
    wall_shortcut_pairs_3r: int
    same_side_rejection_3r: float
    same_side_pairs_3r: int
    latent_geodesic_spearman: float
    near_pairs: int
    d_avg: float
    r_neigh: float
    #: what the latent distances are ranked against: "geodesic" or "state"
    true_distance: str = "geodesic"

    def to_dict(self) -> dict:
        return asdict(self)


def _latents_per_context(model, ds) -> np.ndarray:
    """Encode every frame of a dataset, binding each episode's context: (N, T+1, D)."""
    n, t1 = ds.obs.shape[:2]
    if ds.context_index is None:
        return model.encode(ds.obs.reshape(n * t1, 64, 64, 3)).reshape(n, t1, -1)
    z = np.empty((n, t1, model.latent_dim), np.float32)
    for ci in np.unique(ds.context_index):
        eps = np.flatnonzero(ds.context_index == ci)
        bound = model.bind_context(ds.context_images[ci])
        z[eps] = bound.encode(ds.obs[eps].reshape(-1, 64, 64, 3)).reshape(len(eps), t1, -1)
    return z


def _bound(model, ds, ep: int):
    if ds.context_index is None:
        return model
    return model.bind_context(ds.context_images[ds.context_index[ep]])


def diagnose(model, ds, env, *, tau_t: float = 2.0, k: int = 1, seed: int = 0,
             n_pairs: int = 4000, n_graph: int = 1500, knn: int = 8) -> DiagnoseResult:
    """Quality figures of ``model`` on the held-out dataset ``ds`` of environment ``env``.

    For parameterised environments the geometric figures use the first context only.
    """
    rng = np.random.default_rng(seed)
    cal = model.calibration
    r_neigh = R_NEIGH_SCALE * float(cal.d_avg)
    if int(tau_t) not in cal.log_density_thresholds:
        raise ValueError(f"tau_t={tau_t} is not calibrated for this model; calibrated: "
                         f"{sorted(cal.log_density_thresholds)}")
    thr = cal.log_density_thresholds[int(tau_t)]
    z_all = _latents_per_context(model, ds)
    d = z_all.shape[2]
    u = env.unwrapped
    geodesic = hasattr(u, "geodesic_distances")
    if not geodesic and not hasattr(u, "state_distances"):
        raise ValueError(f"{type(u).__name__} has neither geodesic_distances nor "
                         "state_distances: nothing to rank latent distances against")
    # the points true distances are measured between: the block's (or joint) position
    # where there is a geodesic, the whole true state otherwise
    pos_all = ds.states[..., :2] if geodesic else ds.states
    eps, m0, ctx0 = _first_context(model, ds, len(z_all))

    def true_d(P, Q):
        if geodesic:
            return u.geodesic_distances(P, Q, context=ctx0)
        return u.state_distances(P, Q)

    z_e, pos_e, a_e = z_all[eps], pos_all[eps], ds.actions[eps]
    z, zn = z_e[:, :-1].reshape(-1, d), z_e[:, 1:].reshape(-1, d)
    a = a_e.reshape(-1, a_e.shape[-1])
    retrieval = _retrieval(m0, z_e, a_e, k, rng)
    # dynamics error relative to d_avg
    pred = m0.predict(z, a).mean(0)
    dyn_rel = float(np.linalg.norm(pred - zn, axis=1).mean() / cal.d_avg)
    auc, false_rej = _density_separation(m0, z, zn, thr, rng)
    zf, pf = z_e.reshape(-1, d), pos_e.reshape(-1, pos_e.shape[-1])
    if geodesic:
        lat_sp = latent_position_spearman(zf, pf, n_pairs, rng)
    else:  # no position apart from the state: latent against the state distance
        i, j = rng.integers(0, len(zf), (2, n_pairs))
        lat_sp = float(spearmanr(np.linalg.norm(zf[i] - zf[j], axis=1),
                                 true_d(pf[i], pf[j])).statistic)
    graph_sp, n_graph_pairs = _graph_geodesic_spearman(m0, zf, pf, thr, true_d, n_graph, knn,
                                                       rng)
    walls = (_wall_figures(m0, env, zf, pf, ctx0, r_neigh, thr, true_d, rng) if geodesic
             else _NO_WALL_FIGURES | {"latent_geodesic_spearman": lat_sp})
    return DiagnoseResult(
        env_id=getattr(model, "env_id", ""), encoder_kind=getattr(model, "encoder_kind", ""),
        n_transitions=int(len(z)), tau_t=float(tau_t), retrieval_top1=float(retrieval),
        latent_position_spearman=lat_sp, graph_geodesic_spearman=graph_sp,
        graph_pairs=n_graph_pairs, dynamics_rel_error=dyn_rel, density_auc=auc,
        false_rejection=false_rej, **walls, d_avg=float(cal.d_avg), r_neigh=float(r_neigh),
        true_distance="geodesic" if geodesic else "state")


def _first_context(model, ds, n: int):
    """(episodes, model bound to it, its context parameters) of the first context (every
    episode, the model and None without contexts): the per-model calls use this one."""
    if ds.context_index is None:
        return np.arange(n), model, None
    c0 = ds.context_index[0]
    return (np.flatnonzero(ds.context_index == c0), model.bind_context(ds.context_images[c0]),
            ds.context_params[c0])


def _retrieval(m0, z_e: np.ndarray, a_e: np.ndarray, k: int, rng: np.random.Generator) -> float:
    """Top-1 retrieval: a k-step ensemble-mean rollout against 64 candidates, how often the
    true k-step successor is the closest."""
    hits, trials = 0, 0
    T = z_e.shape[1] - 1
    for _ in range(max(1, 2000 // 64)):
        ei = rng.integers(0, len(z_e), 64)
        ti = rng.integers(0, T - k + 1, 64)
        zp = z_e[ei, ti]
        for i in range(k):
            zp = m0.predict(zp, a_e[ei, ti + i]).mean(0)
        cand = z_e[ei, ti + k]
        dist = ((zp[:, None] - cand[None]) ** 2).sum(-1)
        hits += int((dist.argmin(1) == np.arange(64)).sum())
        trials += 64
    return hits / trials


def _density_separation(m0, z: np.ndarray, zn: np.ndarray, thr: float,
                        rng: np.random.Generator) -> tuple[float, float]:
    """(ROC AUC of the density on true transitions against random pairs, the fraction of
    true transitions it rejects at ``thr``)."""
    logd_true = m0.log_density(z, zn)
    i, j = rng.integers(0, len(z), (2, len(z)))
    logd_rand = m0.log_density(z[i], zn[j])
    auc = float(roc_auc_score(np.r_[np.ones(len(z)), np.zeros(len(z))],
                              np.r_[logd_true, logd_rand]))
    return auc, float((logd_true < thr).mean())


def _graph_geodesic_spearman(m0, zf, pf, thr, true_d, n_graph: int, knn: int,
                             rng: np.random.Generator) -> tuple[float, int]:
    """Shortest paths over a knn graph of accepted short latent edges against the true
    distance: (Spearman's rank correlation, pairs it is computed over)."""
    sel = rng.choice(len(zf), min(n_graph, len(zf)), replace=False)
    zg, pg = zf[sel], pf[sel]
    nn = NearestNeighbors(n_neighbors=knn + 1).fit(zg)
    dist, idx = nn.kneighbors(zg)
    rows = np.repeat(np.arange(len(zg)), knn)
    cols, w = idx[:, 1:].ravel(), dist[:, 1:].ravel()
    ok = (m0.log_density(zg[rows], zg[cols]) >= thr) | (m0.log_density(zg[cols], zg[rows]) >= thr)
    g = csr_matrix((w[ok] + 1e-9, (rows[ok], cols[ok])), shape=(len(zg), len(zg)))
    src = rng.choice(len(zg), 60, replace=False)
    sp = shortest_path(g, directed=False, indices=src)
    tgt = rng.integers(0, len(zg), (len(src), 40))
    lg = sp[np.arange(len(src))[:, None], tgt].ravel()
    P, Q = pg[np.repeat(src, 40)], pg[tgt.ravel()]
    geo = true_d(P, Q)
    fin = np.isfinite(lg) & np.isfinite(geo)
    graph_sp = float(spearmanr(lg[fin], geo[fin]).statistic) if fin.sum() > 10 else float("nan")
    return graph_sp, int(fin.sum())


#: the wall figures of an environment without a geodesic (undefined)
_NO_WALL_FIGURES = {
    "wall_shortcut_rejection": float("nan"), "wall_shortcut_pairs": 0,
    "same_side_rejection": float("nan"), "same_side_pairs": 0,
    "wall_shortcut_rejection_3r": float("nan"), "wall_shortcut_pairs_3r": 0,
    "same_side_rejection_3r": float("nan"), "same_side_pairs_3r": 0, "near_pairs": 0}


def _wall_figures(m0, env, zf, pf, ctx0, r_neigh: float, thr: float, true_d,
                  rng: np.random.Generator) -> dict:
    """The wall-shortcut figures (within r_neigh and 3 r_neigh) and the latent distance's
    rank correlation with the true geodesic, as DiagnoseResult fields."""
    wall_rej, n_wall, same_rej, n_same, n_near = _shortcuts(
        m0, env, zf, pf, ctx0, r_neigh, thr, rng)
    wall_rej3, n_wall3, same_rej3, n_same3, _ = _shortcuts(
        m0, env, zf, pf, ctx0, 3 * r_neigh, thr, rng)
    # latent distance against the true geodesic (for reference beside the position one)
    gi, gj = rng.integers(0, len(pf), (2, 3000))
    geo_pairs = true_d(pf[gi], pf[gj])
    okg = np.isfinite(geo_pairs)
    lat_geo = float(spearmanr(np.linalg.norm(zf[gi] - zf[gj], axis=1)[okg],
                              geo_pairs[okg]).statistic)
    return {"wall_shortcut_rejection": wall_rej, "wall_shortcut_pairs": n_wall,
            "same_side_rejection": same_rej, "same_side_pairs": n_same,
            "wall_shortcut_rejection_3r": wall_rej3, "wall_shortcut_pairs_3r": n_wall3,
            "same_side_rejection_3r": same_rej3, "same_side_pairs_3r": n_same3,
            "latent_geodesic_spearman": lat_geo, "near_pairs": n_near}


def latent_position_spearman(z: np.ndarray, pos: np.ndarray, n_pairs: int,
                             rng: np.random.Generator) -> float:
    """Spearman's rank correlation between latent and true-position Euclidean distances
    over ``n_pairs`` random pairs of frames: z (N, D), pos (N, 2)."""
    i, j = rng.integers(0, len(z), (2, n_pairs))
    return float(spearmanr(np.linalg.norm(z[i] - z[j], axis=1),
                           np.linalg.norm(pos[i] - pos[j], axis=1)).statistic)


def _shortcuts(model, env, zf, pf, ctx, radius, thr, rng, max_pairs=100_000):
    """Pairs of held-out states whose latents lie within ``radius`` (edges the planner could
    take) and whose true geodesic is much longer than the straight line (a wall lies
    between them): the fraction psi rejects, against same-side pairs (geodesic = straight
    line) at matched straight-line distances. Returns (wall rejection, wall pairs,
    same-side rejection, same-side pairs, near pairs)."""
    nb = NearestNeighbors(radius=radius).fit(zf).radius_neighbors(zf, return_distance=False)
    i = np.repeat(np.arange(len(zf)), [len(x) for x in nb])
    j = np.concatenate(nb) if len(nb) else np.zeros(0, int)
    keep = i < j
    i, j = i[keep], j[keep]
    if len(i) > max_pairs:
        sub = rng.choice(len(i), max_pairs, replace=False)
        i, j = i[sub], j[sub]
    eu = np.linalg.norm(pf[i] - pf[j], axis=1)
    geo = np.minimum(env.unwrapped.geodesic_distances(pf[i], pf[j], context=ctx),
                     env.unwrapped.geodesic_distances(pf[j], pf[i], context=ctx))
    # tolerances in units of the state box: the block tasks' [-2, 2]^2 gives the 0.3 and
    # 0.05 these figures were first measured with; Reach's metres and PlanarArm's radians
    # scale alike
    unit = env.unwrapped.cfg.half_size / 2.0
    wall = (geo > 1.5 * eu + 0.3 * unit) | ~np.isfinite(geo)
    same = np.abs(geo - eu) < 0.05 * eu + 0.05 * unit
    rej = (model.log_density(zf[i], zf[j]) < thr) & (model.log_density(zf[j], zf[i]) < thr)
    wall_rej = float(rej[wall].mean()) if wall.any() else float("nan")
    matched = same
    if wall.any():
        lo, hi = np.quantile(eu[wall], [0.05, 0.95])
        matched = same & (eu >= lo) & (eu <= hi)
    same_rej = float(rej[matched].mean()) if matched.any() else float("nan")
    return wall_rej, int(wall.sum()), same_rej, int(matched.sum()), int(len(i))
