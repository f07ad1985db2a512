"""`elast plan`, `elast evaluate` and `elast benchmark`: planning on a simulated task."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from elast_cli.common import (
    ENV_SET_HELP,
    CommandError,
    UsageError,
    bundle_sha,
    check_difficulty,
    check_out_dir,
    check_out_file,
    check_trained_dynamics,
    count,
    default_model_path,
    env_settings,
    load_model,
    make_env,
    non_negative,
    non_negative_float,
    positive_float,
    resolve_env,
    seconds,
    unit_interval,
    write_json,
)
from elast_ompl.mpc import EXECUTORS
from elast_ompl.planner.cfg import ACTION_SAMPLERS, TAU_E_CHOICES, TAU_T_CHOICES
from envs import short_name

__all__ = ["add_parsers", "run_case", "CaseResult", "PLANNER_ALIASES", "PlanSettings", "Planning",
           "build_planning", "planner_cfg", "evaluate", "replay_cases"]

log = logging.getLogger(__name__)


#: CLI names -> elast_ompl planner names (OMPL planners) or baseline names (appendix C)
PLANNER_ALIASES = {"elast": "elast", "rrt": "rrt", "est": "est", "kpiece": "kpiece1",
                   "kpiece1": "kpiece1", "cem": "cem", "collocation": "collocation",
                   "gcbc": "gcbc", "visual_gcbc": "visual_gcbc", "planet": "planet",
                   "latco": "latco", "htm": "htm"}
BASELINES = ("cem", "collocation", "gcbc", "visual_gcbc", "planet", "latco", "htm")
#: the model a baseline loads from beside the bundle (``<bundle>/baselines/<name>``)
COMPANION_OF = {"gcbc": "gcbc", "visual_gcbc": "visual_gcbc", "planet": "planet",
                "latco": "planet", "htm": "htm"}
#: MPCCfg fields set on the command line (``--executor``, ``--n-replan``,
#: ``--progress-window``, ``--progress-tube``)
MPC_KEYS = ("executor", "n_replan", "progress_window", "progress_tube")

#: ELAST ablations (appendix D.2-D.5) as ElastCfg overrides. The beta-VAE ablations (D.1)
#: are models, not planner settings: pass a bundle trained with `elast train --encoder vae`.
ABLATIONS: dict[str, dict] = {
    "no_rejection": {"use_rejection": False},  # D.2
    "single_model": {"single_model": True},  # D.3
    "no_rewire": {"rewire": False},  # D.4
    "no_sparse": {"p_sparse": 0.0, "p_uniform": 0.98},  # D.5: p_sparse = 0 (Fig. 18's rule)
}


@dataclass(frozen=True)
class PlanSettings:
    """What a planning command plans with: the settings `elast plan`, `elast evaluate` and
    `elast benchmark` share (their flags, one field each, None: the task's default), without
    what only one command has (cases, output paths). ``seed`` is the planner and case seed
    (case i of an evaluation has seed ``seed * 100000 + i``); ``model`` a bundle directory
    (None: the shipped one); ``edge_replay_tol`` is kept as given (a number, or "none": no
    tolerance); ``control_duration`` is (MIN, MAX) model steps.

    Built from a command line by ``from_args``, or directly (the evaluation grid's cells);
    ``argv`` gives the flags that mean the same settings, for a command line to show or to
    replay. ``build_planning`` turns settings into what an MPC episode runs with."""

    env: str
    difficulty: str | None = None
    planner: str = "elast"
    model: str | None = None
    seed: int = 0
    n_iter: int | None = None
    time_limit: float | None = None
    tau_t: int | None = None
    tau_e: int | None = None
    edge_replay_tol: str | None = None
    ablation: str | None = None
    action_sampler: str | None = None
    proposal_uniform_fraction: float | None = None
    control_duration: tuple[int, int] | None = None
    step_cost: float | None = None
    executor: str | None = None
    n_replan: int | None = None
    feedback: str | None = None
    shortcut: int | None = None
    progress_window: int | None = None
    progress_tube: float | None = None
    cem_iterations: int | None = None
    cem_horizon: int | None = None
    cem_candidates: int | None = None
    cem_elite: int | None = None
    env_set: tuple[str, ...] = ()
    """``--env-set FIELD=VALUE`` items: environment settings other than the defaults."""

    @classmethod
    def from_args(cls, args, **changes) -> PlanSettings:
        """The settings of a parsed command line (an attribute it lacks keeps its default;
        ``changes`` replace fields, e.g. the planner of a multi-planner command)."""
        given = {f.name: getattr(args, f.name, f.default) for f in dataclasses.fields(cls)}
        given["env_set"] = tuple(given["env_set"] or ())
        return cls(**(given | changes))

    def argv(self) -> list[str]:
        """The command-line arguments for these settings: the environment, then, in field
        order, ``--planner`` and every flag whose value is not its default."""
        out = [self.env]
        for f in dataclasses.fields(self)[1:]:
            value = getattr(self, f.name)
            if f.name == "env_set":
                out += [x for item in value for x in ("--env-set", item)]
            elif value != f.default or f.name == "planner":
                out += ["--" + f.name.replace("_", "-"), _flag_text(value)]
        return out


def _flag_text(value) -> str:
    """A settings value as its flag takes it (a control duration (N, N) as "N", (LO, HI) as
    "LO-HI"; a float in its shortest exact form)."""
    if isinstance(value, tuple):
        lo, hi = value
        return str(lo) if lo == hi else f"{lo}-{hi}"
    return str(value)


def planner_overrides(s: PlanSettings) -> dict:
    """ElastCfg fields the settings give (an ablation first, explicit settings over it),
    with the MPC loop's ``MPC_KEYS`` riding along (``mpc_cfg`` takes them out)."""
    out = dict(ablation_overrides(s.ablation))
    if s.tau_t is not None:
        out["tau_t"] = s.tau_t
    if s.tau_e is not None:
        out["tau_e"] = s.tau_e
    if s.edge_replay_tol is not None:
        tol = s.edge_replay_tol
        out["edge_replay_tol"] = None if str(tol).lower() == "none" else float(tol)
    if s.action_sampler is not None:
        out["action_sampler"] = s.action_sampler
    if s.proposal_uniform_fraction is not None:
        out["proposal_uniform_fraction"] = s.proposal_uniform_fraction
    if s.control_duration is not None:
        out["min_duration"], out["max_duration"] = s.control_duration
    if s.step_cost is not None:
        out["step_cost"] = s.step_cost
    for key in MPC_KEYS:
        if getattr(s, key) is not None:
            out[key] = getattr(s, key)
    return out


def tree_sampler(s: PlanSettings, env_id: str) -> str | None:
    """The action sampler the settings' tree planner will use (``action_sampler``, else the
    task's default), so that a model without the proposal it needs is refused before any
    work; None for a baseline (it draws no expansion actions)."""
    if s.action_sampler is not None:
        return s.action_sampler
    if _planner(s.planner) in BASELINES:
        return None
    from elast_ompl.planner.cfg import env_defaults
    return env_defaults(short_name(env_id)).action_sampler


def _load_model(s: PlanSettings, env_id: str):
    """``load_model`` for planning settings: their ``model`` (or the shipped bundle), with
    the action proposal their tree planner will need checked now."""
    return load_model(env_id, s.model, tree_sampler(s, env_id),
                      sampler_given=s.action_sampler is not None)


def control_duration(text: str) -> tuple[int, int]:
    """'N' or 'MIN-MAX' model steps an expansion holds its action."""
    parts = str(text).split("-")
    try:
        lo, hi = (int(parts[0]), int(parts[-1])) if len(parts) <= 2 else (0, 0)
    except ValueError:
        lo = hi = 0
    if lo < 1 or hi < lo:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give N or MIN-MAX model steps, positive integers with MIN <= MAX "
            "(1 is the paper's one-step expansion)")
    return lo, hi


def ablation_overrides(name: str | None) -> dict:
    if name in (None, "", "none"):
        return {}
    try:
        return ABLATIONS[name]
    except KeyError:
        raise UsageError(f"unknown ablation {name!r}; choose from {sorted(ABLATIONS)} "
                         "(the beta-VAE ablations are models: --model models/BlockS_vae)") from None


def cem_overrides(s: PlanSettings) -> dict:
    """CEMCfg fields the settings give."""
    out = {}
    for flag, name in (("cem_iterations", "iterations"), ("cem_horizon", "horizon"),
                       ("cem_candidates", "candidates"), ("cem_elite", "elite")):
        v = getattr(s, flag)
        if v is not None:
            out[name] = v
    if s.action_sampler is not None:
        out["action_sampler"] = s.action_sampler
    return out


def make_controller(planner: str, model_path: Path | None, env_id: str, seed: int = 0,
                    cem: dict | None = None, collocation: dict | None = None,
                    load: bool = True):
    """The baseline controller for ``planner`` (``BASELINES``); with ``load`` False the
    planners with a model of their own (PlaNet, LatCo, HTM) are built without it, enough
    for the configuration a run records, and a goal policy is None."""
    from elast_ompl.baselines import (
        CEMCfg,
        CEMController,
        CollocationCfg,
        CollocationController,
        GoalPolicyController,
    )
    short = short_name(env_id)
    n_replan = 3 if short == "Hammer" else 25  # C.1, C.4: 3 in Hammer, 25 elsewhere
    path = Path(model_path) if model_path else default_model_path(env_id)
    from training import BundleError
    try:
        if planner == "cem":
            return CEMController(CEMCfg(n_replan=n_replan, seed=seed, **(cem or {})))
        if planner == "collocation":
            return CollocationController(CollocationCfg(n_replan=n_replan,
                                                        **(collocation or {})))
        if planner in ("planet", "latco"):
            from elast_ompl.baselines.planet import (
                LatCoCfg,
                LatCoController,
                PlaNetController,
                PlaNetPlanCfg,
            )
            from training.planet import load_planet
            world = load_planet(path, env_id=env_id) if load else None
            if planner == "planet":
                return PlaNetController(world=world, cfg=PlaNetPlanCfg(
                    n_replan=n_replan, seed=seed, **(cem or {})))
            return LatCoController(world=world, cfg=LatCoCfg(n_replan=n_replan, seed=seed))
        if planner == "htm":
            from elast_ompl.baselines.htm import HTMController, HTMPlanCfg
            from training.htm import load_htm
            memory = load_htm(path, env_id=env_id) if load else None
            return HTMController(memory, HTMPlanCfg(seed=seed))  # C.6: replans every 10
    except ValueError as e:
        raise UsageError(str(e)) from None
    except BundleError as e:
        raise CommandError(str(e)) from None
    if not load:
        return None
    from training import load_goal_policy
    try:
        return GoalPolicyController(load_goal_policy(path, planner, env_id=env_id))
    except BundleError as e:
        raise CommandError(str(e)) from None


def single_thread() -> None:
    """One BLAS and one torch thread, and OMPL's console log at warnings: for the entry
    points that plan (`elast plan`, `elast evaluate`, `elast benchmark`, a grid chunk, the
    report's replays). Planning calls are small matrix products, for which threaded BLAS
    costs more in synchronisation than it gains, the more so on a busy machine; planning
    leaves OMPL's log level alone, and OMPL starts at "debug" (a stock planner's Info
    lines on stdout)."""
    import torch
    from threadpoolctl import threadpool_limits

    from elast_ompl import quiet_ompl
    threadpool_limits(1)
    torch.set_num_threads(1)
    quiet_ompl("warn")


def _planner(name: str) -> str:
    try:
        return PLANNER_ALIASES[name.strip().lower()]
    except KeyError:
        raise UsageError(f"unknown planner {name!r}; choose from "
                         f"{sorted(set(PLANNER_ALIASES) - {'kpiece'})}") from None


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
    n_blocked: int = 0  # steps execution feedback recorded as blocked


def mpc_cfg(env_id: str, n_iter: int | None, time_limit: float | None, seed: int,
            keep_observations: bool = False, feedback: str | None = None,
            shortcut: int | None = None, **planner_overrides):
    """The MPCCfg of a command; ``feedback`` "on"/"off" overrides the env's default,
    ``shortcut`` the executor's look-ahead (``MPCCfg.shortcut``), an ``executor`` among the
    overrides the env's executor (``MPCCfg.executor``)."""
    from elast_ompl import ElastCfg, MPCCfg
    from elast_ompl.feedback import FeedbackCfg
    short = short_name(env_id)
    mpc_extra = {k: planner_overrides.pop(k) for k in MPC_KEYS if k in planner_overrides}
    base = ElastCfg.for_env(short, seed=seed, **planner_overrides)
    if n_iter is not None:
        base = base.replace(n_iter=n_iter)
    extra = {}
    if feedback is not None:
        if feedback not in ("on", "off"):
            raise UsageError(f"--feedback takes 'on' or 'off', not {feedback!r}")
        extra["feedback"] = FeedbackCfg() if feedback == "on" else None
    if shortcut is not None:  # the parser checks it (_positive_int), MPCCfg too
        extra["shortcut"] = int(shortcut)
    extra.update(mpc_extra)
    return MPCCfg.for_env(short, planner=base, time_limit=time_limit, seed=seed,
                          keep_observations=keep_observations, **extra)


def recorded_cfg(controller, mpc) -> dict:
    """The ``planner_cfg`` a chunk records: a model-based planner's own config (the
    baseline ``controller``'s, else ELAST's / the stock planners' ``mpc.planner``) plus the
    MPC loop's execution feedback (``mpc_feedback``: the FeedbackCfg fields, or None when
    off) and, for the tree planners, the MPC loop's executor (``mpc_executor``, and the
    "progress" executor's settings, ``mpc_progress``); {} for a
    goal-conditioned policy (no config of its own, no model to correct)."""
    if controller is not None and not hasattr(controller, "cfg"):
        return {}
    own = dataclasses.asdict(controller.cfg if controller is not None else mpc.planner)
    applies = controller is None or getattr(controller, "feedback_mode", None) is not None
    fb = None if mpc.feedback is None or not applies else dataclasses.asdict(mpc.feedback)
    out = {**own, "mpc_feedback": fb}
    if controller is None:  # the tree planners' executor (a baseline executes its own)
        out["mpc_executor"] = mpc.executor
        out["mpc_progress"] = None if mpc.executor != "progress" else {
            "window": mpc.progress_window, "tube": mpc.progress_tube,
            "candidates": mpc.progress_candidates}
    return out


GOAL_POLICIES = ("gcbc", "visual_gcbc")


@dataclass(frozen=True)
class Planning:
    """What MPC episodes of ``settings`` run with: the resolved environment id, the checked
    difficulty, the planner (an elast_ompl planner or a baseline name), the bundle
    directory, the loaded model, a baseline's controller (None: the tree planners) and the
    MPCCfg."""

    settings: PlanSettings
    env_id: str
    difficulty: str | None
    planner: str
    model_path: Path
    model: object | None
    controller: object | None
    cfg: object


def build_planning(s: PlanSettings, *, keep_observations: bool = False,
                   load: bool = True) -> Planning:
    """The model, planner, controller and MPCCfg of ``s``: the one place every planning
    command and the evaluation grid turn settings into an episode's configuration.

    Settings that cannot mean anything are a UsageError before any loading. With ``load``
    False nothing is read from disk (no model, no goal policy; CEM's and collocation's
    controllers are configs only), enough to know the configuration a run records."""
    env_id = resolve_env(s.env)
    difficulty = check_difficulty(env_id, s.difficulty)
    planner = _planner(s.planner)
    _check_ablation(planner, s)
    model = _load_model(s, env_id) if load else None
    controller = None
    if planner in BASELINES:
        controller = make_controller(planner, s.model, env_id, s.seed, cem_overrides(s),
                                     load=load)
    cfg = mpc_cfg(env_id, s.n_iter, s.time_limit, s.seed, keep_observations=keep_observations,
                  feedback=s.feedback, shortcut=s.shortcut, **planner_overrides(s))
    model_path = Path(s.model) if s.model else default_model_path(env_id)
    return Planning(s, env_id, difficulty, planner, model_path, model, controller, cfg)


def planner_cfg(s: PlanSettings) -> dict:
    """The ``planner_cfg`` an evaluation of ``s`` records (``recorded_cfg``), as JSON gives it
    back, computed without loading anything (the evaluation grid compares it with a stored
    chunk's to decide whether the chunk is stale); {} for a goal-conditioned policy."""
    run = build_planning(s, load=False)
    if run.planner in GOAL_POLICIES:
        return {}
    return json.loads(json.dumps(recorded_cfg(run.controller, run.cfg)))


def run_case(env, model, planner: str, cfg, case_seed: int, difficulty: str | None,
             controller=None):
    """Sample the test case of ``case_seed`` and run one MPC episode on it (with the
    baseline ``controller`` when given, else the OMPL ``planner``)."""
    from elast_ompl import run_episode
    u = env.unwrapped
    task = u.sample_task(np.random.default_rng(case_seed), difficulty)
    cfg = cfg.replace(seed=case_seed)
    ep = run_episode(env, model, task.goal_image, cfg,
                     planner=controller if controller is not None else planner,
                     context_image=task.context_image, reset_options={"task": task})
    state = np.asarray(ep.infos[-1]["state"]) if ep.infos else np.asarray(task.start)
    return task, ep, final_distance(u, state, np.asarray(task.goal))


def final_distance(u, state: np.ndarray, goal: np.ndarray) -> float:
    """How far an episode ended from its goal, in the task's own terms: the environment's
    state distance where it has one (the cable's segment centres, Metaworld's hand and
    objects), else the Euclidean distance of the state's leading coordinates that the goal
    gives (the block's position, the arm's joints)."""
    if hasattr(u, "state_distances"):
        return float(u.state_distances(state[None], goal[None])[0])
    return float(np.linalg.norm(state[:goal.shape[-1]] - goal))


# --- elast plan -------------------------------------------------------------------
def cmd_plan(args) -> None:
    s = PlanSettings.from_args(args)
    out = check_out_dir(args.out, "--out")
    run = build_planning(s, keep_observations=True)
    env_id, planner = run.env_id, run.planner
    case_seed = s.seed if args.case is None else s.seed * 100_000 + args.case
    env = make_env(env_id, s.env_set)
    try:
        check_trained_dynamics(s.model, env, env_id)
        out.mkdir(parents=True, exist_ok=True)
        single_thread()
        task, ep, dist = run_case(env, run.model, planner, run.cfg, case_seed, run.difficulty,
                                  run.controller)
    finally:
        env.close()
    from elast_cli.figures import save_episode_gif, save_plan_figure
    fig = save_plan_figure(out / f"plan_{args.planner}.png", run.model, task, ep,
                           title=f"{short_name(env_id)} {task.difficulty}, {args.planner}")
    gif = save_episode_gif(out / f"episode_{args.planner}.gif", ep.observations, task.goal_image)
    extra = plan_images_figure(out / f"plan_{args.planner}_images.png", run.controller, ep,
                               f"{short_name(env_id)} {task.difficulty}, {args.planner}")
    summary = {"env_id": env_id, "planner": planner, "seed": args.seed, "case": args.case,
               "case_seed": case_seed,
               "difficulty": task.difficulty, "success": ep.success, "steps": ep.steps,
               "end_reason": ep.end_reason, "final_distance": dist,
               "planning_times_s": ep.planning_times, "n_plans": len(ep.plans),
               "n_approximate": ep.n_approximate, "n_stalls": ep.n_stalls,
               "n_blocked": ep.n_blocked, "messages": ep.messages,
               "picture": str(fig), "gif": str(gif),
               **({"plan_images": str(extra)} if extra else {})}
    write_json(out / f"summary_{args.planner}.json", summary)
    which = f"seed {args.seed}" + ("" if args.case is None else f" case {args.case}")
    print(f"{short_name(env_id)} {task.difficulty} {which}, {args.planner}: "
          f"{'success' if ep.success else 'failure'} in {ep.steps} steps "
          f"({ep.end_reason}), {len(ep.plans)} plans, "
          f"median planning {np.median(ep.planning_times or [0]):.2f} s; "
          f"final distance {dist:.2f}")
    for m in ep.messages:
        print(f"  note: {m}")
    print(f"  picture: {fig}\n  gif: {gif}")
    if extra:
        print(f"  planned images: {extra}")


def plan_images_figure(path: Path, controller, ep, title: str) -> Path | None:
    """For a planner that plans in images (PlaNet and LatCo: the decoder's open-loop
    predictions; HTM: the waypoint images), the first plan's images; for PlaNet and LatCo
    above the frames the episode observed at the same steps while it executed that plan
    (up to the second plan, or the episode's end), the same columns in both rows. None for
    the other planners."""
    images = getattr(controller, "plan_images", None)
    if not images:
        return None
    from elast_cli.figures import save_image_rows
    first = images[0]
    if controller.name == "htm":  # waypoints do not line up with steps
        return save_image_rows(path, [("first plan: waypoints", first)],
                               title=f"{title}: first plan")
    executed = ep.plan_steps[1] if len(ep.plan_steps) > 1 else ep.steps
    n = min(len(first), executed + 1, len(ep.observations))
    rows = [("predicted (open loop)", first[:n]), ("observed", np.asarray(ep.observations[:n]))]
    return save_image_rows(path, rows, title=f"{title}: first plan, steps 0-{n - 1}")


# --- elast evaluate ---------------------------------------------------------------
class CaseLog:
    """The finished cases of one `elast evaluate --json OUT` run, kept in ``OUT.cases.jsonl``
    beside OUT as they finish (a header line with the run's settings, then one JSON line a
    case, flushed to disk), so that an interrupted run loses no finished case and the same
    command resumes it. Removed once OUT is written."""

    def __init__(self, json_path: str | Path, settings: dict):
        self.path = Path(str(json_path) + ".cases.jsonl")
        self.settings = json.loads(json.dumps(settings, default=float))

    def load(self) -> dict[int, CaseResult]:
        """The cases a previous run of the same settings finished ({} if none); a log of
        other settings is a UsageError (the results would mix)."""
        if not self.path.exists():
            return {}
        lines = self.path.read_text().splitlines()
        try:
            head = json.loads(lines[0]) if lines else None
        except ValueError:
            head = None
        if not isinstance(head, dict) or "settings" not in head:
            self.path.unlink()  # the header never made it to disk whole: nothing was kept
            return {}
        if head != {"settings": self.settings}:
            raise UsageError(f"{self.path} holds the finished cases of an evaluation with other "
                             "settings (model, planner, seed, budget or cases); rerun that "
                             "command to resume it, or delete the file to start afresh")
        done: dict[int, CaseResult] = {}
        for ln in lines[1:]:
            try:
                row = CaseResult(**json.loads(ln))
            except (ValueError, TypeError):
                continue  # a line cut short by the interruption: that case runs again
            done[row.case] = row
        return done

    def start(self) -> None:
        """Write the header (atomically) if there is no log; else cut off a last line that
        an interruption left unfinished, so the next case starts on a line of its own."""
        if not self.path.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(json.dumps({"settings": self.settings}, default=float) + "\n")
            os.replace(tmp, self.path)
            return
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            with open(self.path, "r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)

    def add(self, row: CaseResult) -> None:
        self._append(dataclasses.asdict(row))

    def _append(self, obj: dict) -> None:
        with open(self.path, "a") as fh:
            fh.write(json.dumps(obj, default=float) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during `elast evaluate`: ``done`` cases of ``total`` finished."""

    def __init__(self, done: list[CaseResult], total: int, log: CaseLog | None):
        super().__init__(f"{len(done)} of {total} cases finished")
        self.done, self.total, self.log = done, total, log


def evaluate(run: Planning, cases: int, first_case: int = 0, progress: bool = True,
             case_log: CaseLog | None = None) -> dict:
    """Success rate of ``run`` (``build_planning``) over ``cases`` test cases (case i uses
    seed * 100000 + i, i from ``first_case``); a baseline runs through its controller.
    The caller sets the process up for planning (``single_thread``), as the entry points do.

    With ``case_log`` every finished case is kept on disk at once and the cases a previous,
    interrupted run of the same settings finished are taken from it, not run again; an
    interruption raises EvaluationInterrupted with the finished cases."""
    from tqdm.auto import tqdm

    s, cfg, env_id, planner = run.settings, run.cfg, run.env_id, run.planner
    model, controller, seed, difficulty = run.model, run.controller, s.seed, run.difficulty
    env = make_env(env_id, s.env_set)
    try:
        check_trained_dynamics(run.model_path, env, env_id)  # before the case log
        step_limit = cfg.step_limit(env)  # n_max, or where None the env's own limit
        done = case_log.load() if case_log is not None else {}
        if case_log is not None:
            case_log.start()
    except BaseException:
        env.close()
        raise
    rows: list[CaseResult] = []
    t0 = time.perf_counter()
    try:
        bar = tqdm(range(first_case, first_case + cases), desc=f"evaluate {planner}",
                   disable=not progress)
        for i in bar:
            case_seed = seed * 100_000 + i
            if i in done:
                rows.append(done[i])
                continue
            _, ep, dist = run_case(env, model, planner, cfg, case_seed, difficulty, controller)
            rows.append(CaseResult(i, case_seed, bool(ep.success), int(ep.steps), ep.end_reason,
                                   [float(t) for t in ep.planning_times], int(ep.n_approximate),
                                   dist, int(ep.n_blocked)))
            if case_log is not None:
                case_log.add(rows[-1])
            bar.set_postfix(success=f"{np.mean([r.success for r in rows]):.2f}")
    except KeyboardInterrupt:
        raise EvaluationInterrupted(rows, cases, case_log) from None
    finally:
        env.close()
    times = np.array([t for r in rows for t in r.planning_times]) if rows else np.zeros(0)
    succ = np.array([r.success for r in rows], bool)
    steps_ok = [r.steps for r in rows if r.success]
    return {
        "env_id": env_id, "planner": planner, "difficulty": difficulty, "seed": seed,
        "n_cases": cases, "first_case": first_case, "n_iter": cfg.planner.n_iter,
        "time_limit_s": s.time_limit,
        "n_replan": cfg.n_replan, "n_max": step_limit,
        "shortcut": cfg.shortcut if controller is None else None,  # the tree planners' executor
        "success_rate": float(succ.mean()) if len(succ) else 0.0,
        "steps_success_mean": float(np.mean(steps_ok)) if steps_ok else None,
        "planning_time_median_s": float(np.median(times)) if len(times) else None,
        "planning_time_p10_s": float(np.percentile(times, 10)) if len(times) else None,
        "planning_time_p90_s": float(np.percentile(times, 90)) if len(times) else None,
        "n_queries": int(len(times)), "wall_s": time.perf_counter() - t0,
        "resumed_cases": len(done),
        "planner_cfg": recorded_cfg(controller, cfg),
        "cases": [r.__dict__ for r in rows],
        "ablation": s.ablation, "model": s.model or "shipped",
    }


def _check_ablation(planner: str, s: PlanSettings) -> None:
    """Refuse settings that a baseline ``planner`` has no use for (the tree planners'
    expansion, execution and replanning settings)."""
    if s.ablation and planner in BASELINES:
        raise UsageError(f"--ablation changes ELAST's planner; it does not apply to "
                         f"the {planner} baseline")
    if s.action_sampler is not None and planner in BASELINES and planner != "cem":
        raise UsageError(f"--action-sampler picks the actions of ELAST's expansions, the "
                         f"stock planners' controls and CPC-CEM's first population; the "
                         f"{planner} baseline samples no actions from the model's proposal")
    if s.proposal_uniform_fraction is not None and planner in BASELINES:
        raise UsageError(f"--proposal-uniform-fraction mixes the tree planners' expansion "
                         f"actions; it does not apply to the {planner} baseline")
    cem_flags = [f for f in ("cem_iterations", "cem_horizon", "cem_candidates", "cem_elite")
                 if getattr(s, f) is not None]
    if cem_flags and planner not in ("elast", "rrt", "est", "kpiece1", "cem", "planet"):
        raise UsageError(f"--{cem_flags[0].replace('_', '-')} sets the CEM of the cem and "
                         f"planet baselines; the {planner} baseline runs no CEM")
    for flag in ("control_duration", "step_cost", "executor", "n_replan", "progress_window",
                 "progress_tube"):
        if getattr(s, flag) is not None and planner in BASELINES:
            raise UsageError(f"--{flag.replace('_', '-')} applies to the tree planners (ELAST, "
                             f"rrt, est, kpiece1); the {planner} baseline grows no tree and "
                             f"executes and replans on its own schedule (Table 7)")
    if s.shortcut is not None and planner in BASELINES:
        raise UsageError(f"--shortcut is the tree planners' executor (ELAST, rrt, est, "
                         f"kpiece1); the {planner} baseline executes its own actions")
    progress = [f for f in ("progress_window", "progress_tube") if getattr(s, f) is not None]
    if progress and planner not in BASELINES:
        from elast_ompl.planner.cfg import env_defaults
        executor = s.executor or env_defaults(short_name(resolve_env(s.env))).executor
        if executor != "progress":
            raise UsageError(f"--{progress[0].replace('_', '-')} sets the progress executor; "
                             f"this run's executor is {executor!r}: add --executor progress")


def evaluate_from_args(args, keep_cases: bool = False) -> dict:
    """``evaluate`` with the arguments of `elast evaluate`; ``keep_cases`` keeps finished
    cases beside ``args.json`` (``CaseLog``) and resumes."""
    run = build_planning(PlanSettings.from_args(args))
    case_log = None
    if keep_cases and args.json:
        case_log = CaseLog(args.json, _case_log_settings(run, args.cases, args.first_case))
    return evaluate(run, args.cases, first_case=args.first_case, progress=not args.quiet,
                    case_log=case_log)


def _case_log_settings(run: Planning, cases: int, first_case: int) -> dict:
    """What an evaluation's case log must match to be resumed: the settings, the cases and
    the checksums of the model and of the companion (baseline, proposal) it plans with."""
    s, planner, model_path = run.settings, run.planner, run.model_path
    baseline_sha = (bundle_sha(model_path / "baselines" / COMPANION_OF[planner])
                    if planner in COMPANION_OF else None)
    settings = {"env_id": run.env_id, "planner": planner, "model": str(model_path),
                "model_sha256": bundle_sha(model_path), "baseline_sha256": baseline_sha,
                "difficulty": run.difficulty,
                "seed": s.seed, "first_case": first_case, "cases": cases,
                "ablation": s.ablation, "n_iter": s.n_iter,
                "time_limit": s.time_limit, "feedback": s.feedback,
                "shortcut": s.shortcut,
                "overrides": planner_overrides(s), "cem": cem_overrides(s)}
    if s.env_set:  # absent otherwise, so the case logs from before the flag resume
        # the settings as the environment takes them: the same ones given in another order,
        # or spelt otherwise ("32" and "32.0" for a float), resume the same log
        settings["env_set"] = dict(sorted(env_settings(run.env_id, s.env_set).items()))
    if s.action_sampler not in (None, "uniform"):
        # the proposal can be retrained beside an unchanged model
        settings["proposal_sha256"] = bundle_sha(model_path / "proposal")
    return settings


def replay_cases(settings, cases: list[int], keep_observations: bool = False) -> list:
    """Rerun test cases of planning ``settings`` (PlanSettings, or a parsed `elast evaluate`
    command line; episodes are deterministic under their seeds): [(task, EpisodeResult)],
    for pictures of stored results. The caller sets the process up for planning
    (``single_thread``)."""
    s = settings if isinstance(settings, PlanSettings) else PlanSettings.from_args(settings)
    run = build_planning(s, keep_observations=keep_observations)
    env = make_env(run.env_id, s.env_set)
    try:
        out = []
        for i in cases:
            task, ep, _ = run_case(env, run.model, run.planner, run.cfg, s.seed * 100_000 + i,
                                   run.difficulty, run.controller)
            out.append((task, ep))
        return out
    finally:
        env.close()


def cmd_evaluate(args) -> None:
    if args.json:
        check_out_file(args.json, "--json")
    single_thread()
    try:
        res = evaluate_from_args(args, keep_cases=True)
    except EvaluationInterrupted as e:
        ok = sum(r.success for r in e.done)
        where = (f"kept in {e.log.path}; rerun the same command to resume" if e.log else
                 "pass --json FILE to keep finished cases and resume; to go on without it, "
                 f"rerun with --first-case {args.first_case + len(e.done)} --cases "
                 f"{e.total - len(e.done)}")
        cases = ", ".join(f"{r.case}:{'ok' if r.success else 'fail'}" for r in e.done)
        print(f"interrupted: {len(e.done)} of {e.total} cases finished ({ok} successes)"
              f"{': ' + cases if cases and not e.log else ''}; {where}", file=sys.stderr)
        raise SystemExit(130) from None
    res["command"] = "elast " + " ".join(sys.argv[1:]) if sys.argv else ""
    if args.json:
        write_json(args.json, res)
        Path(str(args.json) + ".cases.jsonl").unlink(missing_ok=True)
    print(f"{short_name(res['env_id'])} {res['difficulty'] or 'default'} {args.planner}: "
          f"success {res['success_rate']:.2f} over {res['n_cases']} cases; planning time "
          f"median {res['planning_time_median_s'] or 0:.3f} s")


# --- elast benchmark --------------------------------------------------------------
def cmd_benchmark(args) -> None:
    from elast_cli.ompl_bench import run_benchmark
    for flag in ("feedback", "shortcut", "executor", "n_replan", "progress_window",
                 "progress_tube"):
        if getattr(args, flag, None) is not None:
            raise UsageError(f"--{flag.replace('_', '-')} belongs to MPC episodes (elast plan, "
                             "elast evaluate); a benchmark plans single queries, with "
                             "nothing executed")
    env_id = resolve_env(args.env)
    check_difficulty(env_id, args.difficulty)
    check_out_dir(args.out, "--out")
    planners = [_planner(p) for p in args.planners.split(",") if p.strip()]
    if not planners:
        raise UsageError("--planners names no planner; e.g. --planners elast,rrt,est,kpiece1")
    not_ompl = [p for p in planners if p in BASELINES]
    if not_ompl:
        raise UsageError(f"--planners {','.join(not_ompl)}: elast benchmark runs the OMPL "
                         "planners (elast, rrt, est, kpiece1) through ompl.tools.Benchmark; "
                         "the baselines are not OMPL planners: compare them with elast "
                         "evaluate or elast report")
    s = PlanSettings.from_args(args, planner=planners[0])
    run = build_planning(s)  # the model, with every planner's settings checked
    env = make_env(env_id, s.env_set)
    try:
        check_trained_dynamics(s.model, env, env_id)
        u = env.unwrapped
        task = u.sample_task(np.random.default_rng(s.seed), run.difficulty)
        start_image = u.render_state(task.start, task.context)
    finally:
        env.close()
    single_thread()  # the same threads as an episode's queries (and OMPL's log at warnings)
    bound = run.model.bind_context(task.context_image)
    z_start, z_goal = bound.encode(np.stack([start_image, task.goal_image]))
    r = run_benchmark(bound, z_start, z_goal, planners, runs=args.runs,
                      time_limit=s.time_limit, out_dir=Path(args.out), env_id=env_id,
                      n_iter=s.n_iter, seed=s.seed, variant=s.ablation,
                      **planner_overrides(s))
    print(json.dumps(r, indent=1))


def _positive_int(text: str) -> int:
    import argparse
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1 (1: steer to the next waypoint only), "
                                         f"got {n}")
    return n


def add_settings_flags(p) -> None:
    """The flags of the PlanSettings fields (the environment and every planning
    setting), shared by `elast plan`, `elast evaluate` and `elast benchmark`."""
    p.add_argument("env")
    p.add_argument("--model", default=None, help="bundle directory (default: shipped)")
    p.add_argument("--difficulty", default=None, help="easy|medium|hard (env default)")
    p.add_argument("--env-set", action="append", default=None, metavar="FIELD=VALUE",
                   help=ENV_SET_HELP)
    p.add_argument("--seed", type=non_negative, default=0)
    p.add_argument("--n-iter", type=count, default=None,
                   help="planner iterations (default: appendix Table 3)")
    p.add_argument("--time-limit", type=seconds, default=None,
                   help="seconds per planning query, the same for every planner "
                        "(default: none; every planner stops at its iteration budget)")
    p.add_argument("--tau-t", type=int, default=None, choices=TAU_T_CHOICES,
                   help="density percentile")
    p.add_argument("--tau-e", type=int, default=None, choices=TAU_E_CHOICES,
                   help="variance percentile")
    p.add_argument("--edge-replay-tol", default=None,
                   help="executability tolerance of policy edges in d_avg, or 'none'")
    p.add_argument("--ablation", default=None, choices=sorted(ABLATIONS),
                   help="an ELAST ablation of appendix D.2-D.5")
    p.add_argument("--action-sampler", default=None, choices=ACTION_SAMPLERS,
                   help="where expansion actions come from: uniform (the paper's, the "
                        "default), learned (the bundle's action proposal given the "
                        "state) or learned_goal (given the state and the goal); for "
                        "CEM, learned seeds its first population with proposal rollouts")
    p.add_argument("--proposal-uniform-fraction", type=unit_interval, default=None,
                   help="with a learned sampler, the share of actions still drawn "
                        "uniformly (default 0.2)")
    p.add_argument("--control-duration", type=control_duration, default=None,
                   metavar="N|MIN-MAX",
                   help="model steps an expansion holds its action, N or drawn in "
                        "MIN-MAX (the tree planners'; default: the task's, 1 where "
                        "docs/PLANNER.md gives none)")
    p.add_argument("--step-cost", type=non_negative_float, default=None,
                   help="what each model step adds to an edge's cost, in d_avg, on top "
                        "of its latent length (default: the task's, 0 where "
                        "docs/PLANNER.md gives none)")
    p.add_argument("--executor", default=None, choices=EXECUTORS,
                   help="how the MPC loop acts between replans: policy (the one-step "
                        "policy towards the next waypoint, the paper's), plan (the "
                        "plan's own actions, open loop) or progress (of sampled actions, "
                        "the one the model says lands furthest along the path); default: "
                        "the task's")
    p.add_argument("--n-replan", type=count, default=None,
                   help="MPC steps between replans (default: the task's, appendix "
                        "A.1.2 unless docs/PLANNER.md says otherwise)")
    p.add_argument("--feedback", default=None, choices=["on", "off"],
                   help="the MPC loop's execution feedback: a step that fell far short "
                        "of the model's prediction blocks that transition for the rest "
                        "of the episode (default: on for BlockParam, BlockParam8 and "
                        "PlanarArm, off elsewhere)")
    p.add_argument("--shortcut", type=_positive_int, default=None,
                   help="the executor steers to the furthest of the next N waypoints "
                        "that is one executable step away (default 4; 1: every waypoint "
                        "in turn, as the paper's loop)")
    p.add_argument("--progress-window", type=_positive_int, default=None,
                   help="--executor progress: how many waypoints ahead a step may land "
                        "near (default 8)")
    p.add_argument("--progress-tube", type=positive_float, default=None,
                   help="--executor progress: how far from a waypoint, in d_avg, a step "
                        "may land (default 1.0)")
    for name, what in (("iterations", "I"), ("horizon", "H"), ("candidates", "K"),
                       ("elite", "elite size")):
        p.add_argument(f"--cem-{name}", type=count, default=None,
                       help=f"CEM {what} (default: appendix Table 7)")


def add_parsers(sub) -> None:
    names = sorted(set(PLANNER_ALIASES) - {"kpiece"})
    p = sub.add_parser("plan", help="one MPC episode, with a picture and a GIF")
    add_settings_flags(p)
    p.add_argument("--planner", default="elast", help=f"one of {names}")
    p.add_argument("--out", required=True)
    p.add_argument("--case", type=non_negative, default=None,
                   help="rerun test case N of `elast evaluate --seed S` (its task and planner "
                        "seeds; the same episode given the same --model, --difficulty, "
                        "--n-iter, --ablation, --feedback and --shortcut, and an iteration "
                        "budget: under --time-limit plans depend on the machine's speed); "
                        "without it the task and the planner both use --seed")
    p.set_defaults(func=cmd_plan)

    e = sub.add_parser("evaluate", help="success rate over many test cases")
    add_settings_flags(e)
    e.add_argument("--planner", default="elast", help=f"one of {names}")
    e.add_argument("--cases", type=count, default=100)
    e.add_argument("--first-case", type=non_negative, default=0,
                   help="index of the first test case (case i has seed seed * 100000 + i)")
    e.add_argument("--json", default=None,
                   help="write the results here; finished cases are kept beside it as they "
                        "finish (FILE.cases.jsonl), so an interrupted run resumes when the "
                        "same command is run again")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_evaluate)

    b = sub.add_parser("benchmark", help="one query through ompl.tools.Benchmark")
    add_settings_flags(b)
    b.add_argument("--planners", default="elast,rrt,est,kpiece1")
    b.add_argument("--runs", type=count, default=10)
    b.add_argument("--out", required=True)
    b.set_defaults(func=cmd_benchmark)

