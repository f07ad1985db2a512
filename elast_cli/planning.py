"""`elast plan`, `elast evaluate` and `elast benchmark`: planning on a simulated task."""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from elast_cli.common import load_model, resolve_env, short_name, write_json

__all__ = ["add_parsers", "run_case", "CaseResult", "PLANNER_ALIASES"]

log = logging.getLogger(__name__)

#: CLI names -> elast_ompl planner names
PLANNER_ALIASES = {"elast": "elast", "rrt": "rrt", "est": "est", "kpiece": "kpiece1",
                   "kpiece1": "kpiece1"}


def planner_overrides(args) -> dict:
    """ElastCfg fields set on the command line."""
    out = {}
    if getattr(args, "tau_t", None) is not None:
        out["tau_t"] = args.tau_t
    if getattr(args, "tau_e", None) is not None:
        out["tau_e"] = args.tau_e
    tol = getattr(args, "edge_replay_tol", None)
    if tol is not None:
        out["edge_replay_tol"] = None if str(tol).lower() == "none" else float(tol)
    return out


def _planner(name: str) -> str:
    try:
        return PLANNER_ALIASES[name.lower()]
    except KeyError:
        raise SystemExit(f"error: unknown planner {name!r}; choose from "
                         f"{sorted(set(PLANNER_ALIASES) - {'kpiece1'})}") from None


@dataclass(frozen=True)
class CaseResult:
    case: int
    seed: int
    success: bool
    steps: int
    end_reason: str
    planning_times: list[float]
    n_approximate: int
    final_distance: float


def mpc_cfg(env_id: str, n_iter: int | None, time_limit: float | None, seed: int,
            keep_observations: bool = False, **planner_overrides):
    from elast_ompl import ElastCfg, MPCCfg
    short = short_name(env_id)
    base = ElastCfg.for_env(short, seed=seed, **planner_overrides)
    if n_iter is not None:
        base = base.replace(n_iter=n_iter)
    return MPCCfg.for_env(short, planner=base, time_limit=time_limit, seed=seed,
                          keep_observations=keep_observations)


def run_case(env, model, planner: str, cfg, case_seed: int, difficulty: str | None):
    """Sample the test case of ``case_seed`` and run one MPC episode on it."""
    from elast_ompl import run_episode
    u = env.unwrapped
    task = u.sample_task(np.random.default_rng(case_seed), difficulty)
    ep = run_episode(env, model, task.goal_image, cfg.replace(seed=case_seed), planner=planner,
                     context_image=task.context_image, reset_options={"task": task})
    pos = np.asarray(ep.infos[-1]["state"][:2]) if ep.infos else task.start
    return task, ep, float(np.linalg.norm(pos - task.goal))


# --- elast plan -------------------------------------------------------------------
def cmd_plan(args) -> None:
    import envs
    env_id = resolve_env(args.env)
    model = load_model(env_id, args.model)
    planner = _planner(args.planner)
    cfg = mpc_cfg(env_id, args.n_iter, args.time_limit, args.seed, keep_observations=True,
                  **planner_overrides(args))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = envs.make(env_id)
    try:
        task, ep, dist = run_case(env, model, planner, cfg, args.seed, args.difficulty)
    finally:
        env.close()
    from elast_cli.figures import save_episode_gif, save_plan_figure
    fig = save_plan_figure(out / f"plan_{args.planner}.png", model, task, ep,
                           title=f"{short_name(env_id)} {task.difficulty}, {args.planner}")
    gif = save_episode_gif(out / f"episode_{args.planner}.gif", ep.observations, task.goal_image)
    summary = {"env_id": env_id, "planner": planner, "seed": args.seed,
               "difficulty": task.difficulty, "success": ep.success, "steps": ep.steps,
               "end_reason": ep.end_reason, "final_distance": dist,
               "planning_times_s": ep.planning_times, "n_plans": len(ep.plans),
               "n_approximate": ep.n_approximate, "messages": ep.messages,
               "picture": str(fig), "gif": str(gif)}
    write_json(out / f"summary_{args.planner}.json", summary)
    print(f"{short_name(env_id)} {task.difficulty} seed {args.seed}, {args.planner}: "
          f"{'success' if ep.success else 'failure'} in {ep.steps} steps "
          f"({ep.end_reason}), {len(ep.plans)} plans, "
          f"median planning {np.median(ep.planning_times or [0]):.2f} s; "
          f"final distance {dist:.2f}")
    for m in ep.messages:
        print(f"  note: {m}")
    print(f"  picture: {fig}\n  gif: {gif}")


# --- elast evaluate ---------------------------------------------------------------
def evaluate(env_id: str, model, planner: str, cases: int, seed: int, difficulty: str | None,
             n_iter: int | None = None, time_limit: float | None = None, progress: bool = True,
             **planner_overrides) -> dict:
    """Success rate of ``planner`` over ``cases`` test cases (case i uses seed + i)."""
    from tqdm.auto import tqdm

    import envs
    cfg = mpc_cfg(env_id, n_iter, time_limit, seed, **planner_overrides)
    env = envs.make(env_id)
    rows: list[CaseResult] = []
    t0 = time.perf_counter()
    try:
        bar = tqdm(range(cases), desc=f"evaluate {planner}", disable=not progress)
        for i in bar:
            s = seed * 100_000 + i
            _, ep, dist = run_case(env, model, planner, cfg, s, difficulty)
            rows.append(CaseResult(i, s, bool(ep.success), int(ep.steps), ep.end_reason,
                                   [float(t) for t in ep.planning_times], int(ep.n_approximate),
                                   dist))
            bar.set_postfix(success=f"{np.mean([r.success for r in rows]):.2f}")
    finally:
        env.close()
    times = np.array([t for r in rows for t in r.planning_times]) if rows else np.zeros(0)
    succ = np.array([r.success for r in rows], bool)
    steps_ok = [r.steps for r in rows if r.success]
    return {
        "env_id": env_id, "planner": planner, "difficulty": difficulty, "seed": seed,
        "n_cases": cases, "n_iter": cfg.planner.n_iter, "time_limit_s": time_limit,
        "n_replan": cfg.n_replan, "n_max": cfg.n_max,
        "success_rate": float(succ.mean()) if len(succ) else 0.0,
        "steps_success_mean": float(np.mean(steps_ok)) if steps_ok else None,
        "planning_time_median_s": float(np.median(times)) if len(times) else None,
        "planning_time_p10_s": float(np.percentile(times, 10)) if len(times) else None,
        "planning_time_p90_s": float(np.percentile(times, 90)) if len(times) else None,
        "n_queries": int(len(times)), "wall_s": time.perf_counter() - t0,
        "planner_cfg": dataclasses.asdict(cfg.planner),
        "cases": [r.__dict__ for r in rows],
    }


def cmd_evaluate(args) -> None:
    env_id = resolve_env(args.env)
    model = load_model(env_id, args.model)
    res = evaluate(env_id, model, _planner(args.planner), args.cases, args.seed,
                   args.difficulty, n_iter=args.n_iter, time_limit=args.time_limit,
                   progress=not args.quiet, **planner_overrides(args))
    res["model"] = args.model or "shipped"
    res["command"] = "elast " + " ".join(sys.argv[1:]) if sys.argv else ""
    if args.json:
        write_json(args.json, res)
    print(f"{short_name(env_id)} {args.difficulty or 'default'} {args.planner}: success "
          f"{res['success_rate']:.2f} over {res['n_cases']} cases; planning time median "
          f"{res['planning_time_median_s'] or 0:.3f} s")


# --- elast benchmark --------------------------------------------------------------
def cmd_benchmark(args) -> None:
    import envs
    from elast_cli.ompl_bench import run_benchmark
    env_id = resolve_env(args.env)
    model = load_model(env_id, args.model)
    planners = [_planner(p) for p in args.planners.split(",") if p]
    env = envs.make(env_id)
    try:
        u = env.unwrapped
        task = u.sample_task(np.random.default_rng(args.seed), args.difficulty)
        start_image = u.render_state(task.start, task.context)
    finally:
        env.close()
    bound = model.bind_context(task.context_image)
    z_start, z_goal = bound.encode(np.stack([start_image, task.goal_image]))
    r = run_benchmark(bound, z_start, z_goal, planners, runs=args.runs,
                      time_limit=args.time_limit, out_dir=Path(args.out), env_id=env_id,
                      n_iter=args.n_iter, seed=args.seed, **planner_overrides(args))
    print(json.dumps(r, indent=1))


def add_parsers(sub) -> None:
    def common(p, cases=False):
        p.add_argument("env")
        p.add_argument("--model", default=None, help="bundle directory (default: shipped)")
        p.add_argument("--difficulty", default=None, help="easy|medium|hard (env default)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--n-iter", type=int, default=None,
                       help="planner iterations (default: appendix Table 3)")
        p.add_argument("--time-limit", type=float, default=None,
                       help="seconds per planning query, the same for every planner")
        p.add_argument("--tau-t", type=int, default=None, help="density percentile (1,2,3,5)")
        p.add_argument("--tau-e", type=int, default=None, help="variance percentile (95,98,99)")
        p.add_argument("--edge-replay-tol", default=None,
                       help="executability tolerance of policy edges in d_avg, or 'none'")

    p = sub.add_parser("plan", help="one MPC episode, with a picture and a GIF")
    common(p)
    p.add_argument("--planner", default="elast")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_plan)

    e = sub.add_parser("evaluate", help="success rate over many test cases")
    common(e)
    e.add_argument("--planner", default="elast")
    e.add_argument("--cases", type=int, default=100)
    e.add_argument("--json", default=None)
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_evaluate)

    b = sub.add_parser("benchmark", help="one query through ompl.tools.Benchmark")
    common(b)
    b.add_argument("--planners", default="elast,rrt,est,kpiece")
    b.add_argument("--runs", type=int, default=10)
    b.add_argument("--out", required=True)
    b.set_defaults(func=cmd_benchmark)

