"""Planner speed on the shipped BlockS model: ELAST against the model-call floor and OMPL.

    python benchmarks/plan_speed.py [--quick] [--json] [--quality-dump FILE]

One thread throughout (OMP/OPENBLAS/MKL_NUM_THREADS=1 before numpy and torch are imported,
``torch.set_num_threads(1)``). The query is BlockS "hard" task 0
(``sample_task(default_rng(0), "hard")``), start and goal images encoded with the model.
Sections:

1. ELAST query time (wall time of ``elast_ompl.plan``) at n_iter = 1k, 5k, 10k, 50k: median
   and spread (min, max) over planner seeds 0..R-1 (R = 20; 5 at 50k).
2. The floor: the same number of batched model evaluations on their own, ceil(n_iter / 64)
   times ``model.predict(z[64], a[64])`` + ``model.log_density(z[64], z'[64])`` on latents of
   a real tree (z' = the ensemble mean); measured interleaved with the ELAST queries (one
   floor run after each query) so that both see the same machine load. Ratio = median ELAST
   / median floor.
3. OMPL's ``oc.RRT``, ``oc.EST``, ``oc.KPIECE1`` on the same problem (``plan_with`` with a
   time limit; a run ends at its first exact solution or at the limit, 5 runs each):
   propagations per second (total ``n_iter_done`` / total ``time_s``), and ELAST's candidate
   expansions per second (5000 / median query time at 5k) as a ratio to each. The cost of
   one propagate call (``LatentPropagator``, the stock planners' one-state propagator) is
   measured on its own, split into the model's B = 1 calls and the propagator's overhead;
   1 / (one ``si.propagate`` call) is the bound no stock planner can beat on this model.
4. Peak memory of a 50k query: tracemalloc peak (numpy and Python allocations) and the
   growth of the process's peak RSS.
5. Growth of the median query time from 5k to 50k iterations.
6. Quality: exact-solution fraction and mean path cost of 20 hard queries (tasks
   ``default_rng(i)``, planner seed i, i = 0..19) at n_iter = 10000.
7. Learned action proposals (``ElastCfg.action_sampler``; needs the bundle's
   ``proposal/``): the per-expansion cost of ``learned`` against ``uniform`` at 5k
   (median query time / n_iter, the two interleaved over the same planner seeds), and the
   proposal's own cost per batch of 64 draws against the floor's predict + log_density.

The last line with ``--json`` is one JSON object (``query_s_5k``, ``ratio_to_floor_5k``,
``expansion_ratio_vs_stock_min``, ``growth_5k_to_50k``, ...). ``--quick``: fewer repeats and a
shorter stock run (about 30 s). Timings on a shared machine are noisy: compare ratios, not
absolute seconds, between runs.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

import elast_ompl  # noqa: E402
import envs  # noqa: E402
import training  # noqa: E402
from elast_ompl import ElastCfg  # noqa: E402
from training.paths import MODELS_DIR  # noqa: E402

MODEL_DIR = MODELS_DIR / "BlockS"
STOCK = ("rrt", "est", "kpiece1")


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def encode_task(model, u, seed: int) -> tuple[np.ndarray, np.ndarray]:
    task = u.sample_task(np.random.default_rng(seed), "hard")
    zs = model.encode(u.render_state(task.start)[None])[0]
    zg = model.encode(task.goal_image[None])[0]
    return zs, zg


def stats(ts) -> dict:
    ts = np.asarray(ts, float)
    return {"median": float(np.median(ts)), "min": float(ts.min()), "max": float(ts.max()),
            "n": int(ts.size)}


class Floor:
    """ceil(n_iter / B) batched predict + log_density calls on latents of a real tree."""

    def __init__(self, model, states: np.ndarray, batch: int, n_batches_max: int, seed: int = 0):
        rng = np.random.default_rng(seed)
        lo, hi = model.action_low, model.action_high
        self.model, self.batch = model, batch
        self.z = [states[rng.integers(0, len(states), batch)] for _ in range(n_batches_max)]
        self.a = [rng.uniform(lo, hi, (batch, len(lo))).astype(np.float32)
                  for _ in range(n_batches_max)]
        self.zn = [model.predict(z, a).mean(axis=0).astype(np.float32)
                   for z, a in zip(self.z, self.a)]

    def run(self, n_iter: int) -> float:
        nb = math.ceil(n_iter / self.batch)
        m, z, a, zn = self.model, self.z, self.a, self.zn
        t0 = time.perf_counter()
        for i in range(nb):
            m.predict(z[i], a[i])
            m.log_density(z[i], zn[i])
        return time.perf_counter() - t0


def time_queries(model, zs, zg, n_iter: int, seeds, floor: Floor) -> tuple[list, list, object]:
    q, f = [], []
    res = None
    for s in seeds:
        cfg = ElastCfg(n_iter=n_iter, seed=s)
        t0 = time.perf_counter()
        res = elast_ompl.plan(model, zs, zg, cfg)
        q.append(time.perf_counter() - t0)
        f.append(floor.run(n_iter))
    return q, f, res


def propagate_cost(model, zs, zg, repeats: int = 2000) -> dict:
    """One LatentPropagator call on its own (as a Python call and through si.propagate, as
    the planners call it), and the model's B = 1 calls it makes."""
    from elast_ompl.problem import build_problem
    from elast_ompl.spaces import arrays_to_path

    out = {}
    lo, hi = model.action_low, model.action_high
    act = (0.5 * (lo + hi) + 0.3 * (hi - lo)).astype(np.float32)[None]
    with build_problem(model, zs, zg, ElastCfg()) as prob:
        prop, si = prob.propagator, prob.si
        start, result = si.allocState(), si.allocState()
        ctrl_path = arrays_to_path(si, np.zeros((2, len(zs))), act)
        ctrl = ctrl_path.getControl(0)
        start[0:len(zs)] = zs.tolist()

        def timeit(fn, n):
            ts = []
            for _ in range(5):
                t0 = time.perf_counter()
                for _ in range(n):
                    fn()
                ts.append((time.perf_counter() - t0) / n)
            return float(np.median(ts))

        n0, r0 = prop.n_calls, prop.n_rejected
        out["python_call_us"] = 1e6 * timeit(lambda: prop(start, ctrl, 1.0, result), repeats)
        out["si_propagate_us"] = 1e6 * timeit(lambda: si.propagate(start, ctrl, 1, result),
                                              repeats)
        out["rejected_fraction"] = (prop.n_rejected - r0) / max(prop.n_calls - n0, 1)
        z = zs[None].astype(np.float32)
        zn = model.predict(z, act).mean(axis=0).astype(np.float32)
        out["model_predict_b1_us"] = 1e6 * timeit(lambda: model.predict(z, act), repeats)
        out["model_log_density_b1_us"] = 1e6 * timeit(lambda: model.log_density(z, zn),
                                                      repeats)
        out["propagator_overhead_us"] = (out["python_call_us"] - out["model_predict_b1_us"]
                                         - out["model_log_density_b1_us"])
        start = result = ctrl = ctrl_path = None  # drop the OMPL objects before close()
    return out


def stock_rates(model, zs, zg, time_limit: float, repeats: int) -> dict:
    """Propagations per second of each stock planner: total propagations over total solve
    time of ``repeats`` runs (a run ends at its first exact solution or at the limit)."""
    out = {}
    for name in STOCK:
        props, secs = [], []
        for rep in range(repeats):
            res = elast_ompl.plan_with(name, model, zs, zg, ElastCfg(n_iter=10**9, seed=rep),
                                       time_limit=time_limit, quiet=True, reseed_ompl=True)
            props.append(int(res.n_iter_done))
            secs.append(float(res.time_s))
        out[name] = {"prop_per_s": sum(props) / sum(secs), "propagations": props,
                     "seconds": secs}
    return out


def memory_50k(model, zs, zg, n_iter: int) -> dict:
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    t0 = time.perf_counter()
    res = elast_ompl.plan(model, zs, zg, ElastCfg(n_iter=n_iter, seed=0))
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"tracemalloc_peak_mb": peak / 2**20, "maxrss_growth_mb": (rss1 - rss0) / 1024,
            "maxrss_mb": rss1 / 1024, "n_nodes": int(res.n_nodes),
            "query_s_under_tracemalloc": dt}


def tree_hash(res) -> str:
    t = res.tree
    h = hashlib.sha1()
    for arr in (t.states, t.parent, t.cost, t.action, t.kind, t.neighbour_count):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(np.ascontiguousarray(res.latents).tobytes())
    return h.hexdigest()[:16]


def proposal_cost(model, zs, zg, reps: int, floor: Floor) -> dict:
    """Section 7: learned against uniform expansion actions at n_iter = 5000."""
    from elast_ompl.planner.actions import ProposalControls
    n = 5000
    t_uni, t_learn, nodes = [], [], []
    for s in range(reps):
        for sampler, ts in (("uniform", t_uni), ("learned", t_learn)):
            cfg = ElastCfg(n_iter=n, seed=s, action_sampler=sampler)
            t0 = time.perf_counter()
            res = elast_ompl.plan(model, zs, zg, cfg)
            ts.append(time.perf_counter() - t0)
            if sampler == "learned":
                nodes.append(res.n_nodes)
    controls = ProposalControls.for_cfg(model, ElastCfg(action_sampler="learned"), zg)
    rng = np.random.default_rng(0)
    z, noise = floor.z[0], rng.random((floor.batch, controls.dim))
    k = 2000
    t0 = time.perf_counter()
    for _ in range(k):
        controls.actions(z, noise)
    draw = (time.perf_counter() - t0) / k
    nb = math.ceil(5000 / floor.batch)
    fl = float(np.median([floor.run(5000) for _ in range(5)])) / nb
    return {"n_iter": n, "reps": reps, "uniform_per_expansion_us": 1e6 * np.median(t_uni) / n,
            "learned_per_expansion_us": 1e6 * np.median(t_learn) / n,
            "learned_over_uniform": float(np.median(t_learn) / np.median(t_uni)),
            "learned_nodes_median": float(np.median(nodes)),
            "draw_b64_us": 1e6 * draw, "floor_b64_us": 1e6 * fl,
            "draw_over_floor": draw / fl}


def print_proposal(pr: dict) -> None:
    print(f"\nLearned action proposals at n_iter {pr['n_iter']} ({pr['reps']} seeds, "
          f"interleaved): {pr['uniform_per_expansion_us']:.2f} us per expansion uniform, "
          f"{pr['learned_per_expansion_us']:.2f} us learned: {pr['learned_over_uniform']:.2f}x; "
          f"64 proposal draws {pr['draw_b64_us']:.0f} us against {pr['floor_b64_us']:.0f} us "
          f"for the floor's predict + log_density ({pr['draw_over_floor']:.2f}x)")


def quality(model, u, n_queries: int, n_iter: int) -> tuple[dict, list]:
    rows = []
    for i in range(n_queries):
        zs, zg = encode_task(model, u, i)
        res = elast_ompl.plan(model, zs, zg, ElastCfg(n_iter=n_iter, seed=i))
        rows.append({"task": i, "status": res.status.name, "exact": bool(res.exact),
                     "cost": float(res.cost), "n_nodes": int(res.n_nodes),
                     "n_rewired": int(res.n_rewired), "path_len": int(len(res.latents)),
                     "time_s": float(res.time_s), "tree_hash": tree_hash(res)})
    exact = [r for r in rows if r["exact"]]
    summary = {"n_queries": n_queries, "n_iter": n_iter,
               "exact_fraction": len(exact) / n_queries,
               "mean_cost_exact": float(np.mean([r["cost"] for r in exact])) if exact else None,
               "mean_cost_all": float(np.mean([r["cost"] for r in rows])),
               "mean_nodes": float(np.mean([r["n_nodes"] for r in rows]))}
    return summary, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (about 30 s)")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    ap.add_argument("--quality-dump", help="write the per-query quality rows to this file")
    ap.add_argument("--no-quality", action="store_true", help="skip the quality section")
    ap.add_argument("--no-stock", action="store_true", help="skip the OMPL section")
    ap.add_argument("--proposal-only", action="store_true",
                    help="only the learned-proposal section")
    ap.add_argument("--quality-only", action="store_true",
                    help="only the quality section (compare two versions of the planner)")
    args = ap.parse_args()
    if args.quality_only:
        model = training.load_bundle(MODEL_DIR)
        summ, rows = quality(model, envs.make("BlockS").unwrapped, 20, 10000)
        print(f"planner: {os.path.dirname(elast_ompl.__file__)}")
        for r in rows:
            print(f"task {r['task']:>2} {r['status']:>12} cost {r['cost']:9.4f} nodes "
                  f"{r['n_nodes']:>5} rewired {r['n_rewired']:>4} tree {r['tree_hash']}")
        print(json.dumps(summ))
        if args.quality_dump:
            with open(args.quality_dump, "w") as fh:
                json.dump({"summary": summ, "rows": rows}, fh, indent=1)
        return

    reps = {1000: 20, 5000: 20, 10000: 20, 50000: 5}
    stock_t, stock_reps = 2.0, 5
    if args.quick:
        reps = {1000: 5, 5000: 8, 10000: 5, 50000: 2}
        stock_t, stock_reps = 0.5, 2

    model = training.load_bundle(MODEL_DIR)
    env = envs.make("BlockS")
    u = env.unwrapped
    zs, zg = encode_task(model, u, 0)
    batch = ElastCfg().batch_size

    warm = elast_ompl.plan(model, zs, zg, ElastCfg(n_iter=5000, seed=123))  # warm-up
    floor = Floor(model, warm.tree.states, batch, math.ceil(max(reps) / batch))
    floor.run(5000)
    has_proposal = getattr(model, "action_proposal", None) is not None
    if args.proposal_only:
        if not has_proposal:
            sys.exit(f"error: {MODEL_DIR} has no action proposal (elast train-proposal)")
        pr = proposal_cost(model, zs, zg, 5 if args.quick else 20, floor)
        print_proposal(pr)
        print(f"Target: learned_over_uniform_le_1.5 "
              f"{'met' if pr['learned_over_uniform'] <= 1.5 else 'NOT met'}")
        if args.json:
            print(json.dumps({"proposal": pr}, default=float))
        return

    out: dict = {"device": f"{cpu_name()}, {os.cpu_count()} cores, 1 thread",
                 "python": platform.python_version(), "numpy": np.__version__,
                 "elast_ompl": os.path.dirname(elast_ompl.__file__)}
    print(f"ELAST query time on BlockS hard task 0, one thread ({out['device']})")
    print(f"{'n_iter':>7} {'reps':>5} {'median s':>10} {'min s':>8} {'max s':>8} "
          f"{'floor s':>9} {'ratio':>6} {'nodes':>6} {'status':>12}")
    med = {}
    for n, r in reps.items():
        q, f, res = time_queries(model, zs, zg, n, range(r), floor)
        sq, sf = stats(q), stats(f)
        med[n] = sq["median"]
        key = f"{n // 1000}k"
        out[f"query_s_{key}"] = sq["median"]
        out[f"query_{key}"] = sq
        out[f"floor_s_{key}"] = sf["median"]
        out[f"ratio_to_floor_{key}"] = sq["median"] / sf["median"]
        print(f"{n:>7} {r:>5} {sq['median']:>10.4f} {sq['min']:>8.4f} {sq['max']:>8.4f} "
              f"{sf['median']:>9.4f} {sq['median'] / sf['median']:>6.2f} {res.n_nodes:>6} "
              f"{res.status.name:>12}")
    out["growth_5k_to_50k"] = med[50000] / med[5000]
    print(f"floor: ceil(n_iter/{batch}) x (predict + log_density) at B = {batch}; "
          f"growth of the median query time 5k -> 50k: {out['growth_5k_to_50k']:.2f}x "
          f"(10x the iterations)")

    exp_rate = 5000 / med[5000]
    out["elast_expansions_per_s_5k"] = exp_rate
    if not args.no_stock:
        pc = propagate_cost(model, zs, zg, repeats=500 if args.quick else 2000)
        out["propagate_call"] = pc
        print("\nOne stock-planner propagation (LatentPropagator, ensemble mean, B = 1): "
              f"{pc['python_call_us']:.1f} us as a Python call, {pc['si_propagate_us']:.1f} us "
              f"through si.propagate; of that model.predict {pc['model_predict_b1_us']:.1f} us "
              f"+ model.log_density {pc['model_log_density_b1_us']:.1f} us, propagator "
              f"{pc['propagator_overhead_us']:.1f} us")
        sr = stock_rates(model, zs, zg, stock_t, stock_reps)
        out["stock"] = sr
        print(f"\nOMPL stock planners, {stock_reps} runs each (each ends at its first exact "
              f"solution or after {stock_t:g} s); ELAST at 5k: {exp_rate:,.0f} candidate "
              "expansions/s")
        print(f"{'planner':>8} {'propagations/s':>15} {'ELAST / planner':>16} "
              f"{'propagations':>13} {'seconds':>8}")
        for name, v in sr.items():
            ratio = exp_rate / v["prop_per_s"]
            out[f"expansion_ratio_vs_{name}"] = ratio
            print(f"{name:>8} {v['prop_per_s']:>15,.0f} {ratio:>16.2f} "
                  f"{sum(v['propagations']):>13,} {sum(v['seconds']):>8.2f}")
        fastest = max(sr, key=lambda k: sr[k]["prop_per_s"])
        out["fastest_stock"] = fastest
        out["expansion_ratio_vs_stock_min"] = exp_rate / sr[fastest]["prop_per_s"]
        # the most a stock planner could reach: propagation only, its own work free
        bound = 1e6 / pc["si_propagate_us"]
        out["propagation_bound_per_s"] = bound
        out["expansion_ratio_vs_propagation_bound"] = exp_rate / bound
        print(f"{'bound':>8} {bound:>15,.0f} {exp_rate / bound:>16.2f}   (1 / one "
              "si.propagate call: a stock planner whose own work cost nothing)")

    mem = memory_50k(model, zs, zg, 50000)
    out["memory_50k"] = mem
    print(f"\nMemory of one 50k query ({mem['n_nodes']} nodes): tracemalloc peak "
          f"{mem['tracemalloc_peak_mb']:.2f} MB; peak RSS grew by {mem['maxrss_growth_mb']:.1f} MB "
          f"(peak RSS {mem['maxrss_mb']:.0f} MB, the model and torch included)")

    if not args.no_quality:
        nq = 20
        summ, rows = quality(model, u, nq, 10000)
        out["quality"] = summ
        print(f"\nQuality, {nq} hard tasks at n_iter = 10000: exact {summ['exact_fraction']:.2f}, "
              f"mean cost (exact plans) {summ['mean_cost_exact']}, mean cost (all) "
              f"{summ['mean_cost_all']:.3f}, mean nodes {summ['mean_nodes']:.0f}")
        if args.quality_dump:
            with open(args.quality_dump, "w") as fh:
                json.dump({"summary": summ, "rows": rows}, fh, indent=1)

    if has_proposal:
        pr = proposal_cost(model, zs, zg, 5 if args.quick else 20, floor)
        out["proposal"] = pr
        print_proposal(pr)

    targets = {"query_5k_le_0.05s": out["query_s_5k"] <= 0.05,
               "ratio_to_floor_5k_le_5": out["ratio_to_floor_5k"] <= 5.0,
               "growth_5k_to_50k_le_15": out["growth_5k_to_50k"] <= 15.0}
    if "expansion_ratio_vs_stock_min" in out:
        targets["expansions_ge_5x_fastest_stock"] = out["expansion_ratio_vs_stock_min"] >= 5.0
    if "proposal" in out:
        targets["learned_over_uniform_le_1.5"] = out["proposal"]["learned_over_uniform"] <= 1.5
    out["targets"] = targets
    print("\nTargets: " + ", ".join(f"{k} {'met' if v else 'NOT met'}"
                                    for k, v in targets.items()))
    if args.json:
        print(json.dumps(out, default=float))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
