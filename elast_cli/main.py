"""`elast`: collect data, train models, diagnose them, plan, evaluate and benchmark.

Every command takes the environment's short name (``BlockS``) or its full id
(``elast/BlockS-v0``); ``--model`` defaults to the bundle shipped for that environment.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from elast_cli.common import (
    ENV_SET_HELP,
    CommandError,
    UsageError,
    check_out_dir,
    check_out_file,
    check_trained_dynamics,
    count,
    env_settings,
    load_model,
    make_env,
    non_negative,
    resolve_env,
    setup_logging,
    write_json,
)

__all__ = ["main"]


def cmd_collect(args) -> None:
    import envs
    env_id = resolve_env(args.env)
    check_out_dir(args.out, "--out")
    settings = env_settings(env_id, args.env_set)
    make_env(env_id, args.env_set, settings).close()  # a refused value: before any file
    r = envs.collect(env_id, args.out, episodes=args.episodes, seed=args.seed,
                     progress=not args.quiet, overwrite=args.overwrite,
                     env_settings=settings, workers=args.workers)
    print(f"{env_id}: {r.episodes} episodes in {args.out} ({r.seconds:.1f} s)")


def _load_data(data: str, env_id: str):
    """A dataset directory, or ``minari:<dataset id>`` (a local Minari dataset)."""
    import envs
    from envs.minari_io import MINARI_PREFIX, load_minari
    try:
        if data.startswith(MINARI_PREFIX):
            ds = load_minari(data[len(MINARI_PREFIX):])
            if envs.resolve_env_id(ds.env_id) != env_id:
                raise ValueError(f"{data} is a dataset of {ds.env_id}, not of {env_id}")
            return ds
        return envs.load_dataset(data, env_id)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        raise CommandError(str(e)) from None


def cmd_export_minari(args) -> None:
    from envs.minari_io import export_minari
    ds = _load_data(args.data, resolve_env(args.env))
    try:
        name = export_minari(ds, args.out, overwrite=args.overwrite)
    except ValueError as e:
        raise CommandError(str(e)) from None
    print(f"{ds.env_id}: {ds.n_episodes} episodes -> Minari dataset {name!r} (train on it: "
          f"elast train {args.env} --data minari:{name} --out ...)")


def cmd_train(args) -> None:
    from training import BundleError, as_training_data, profile, train
    env_id = resolve_env(args.env)
    check_out_dir(args.out, "--out")
    ds = _load_data(args.data, env_id)
    data = as_training_data(ds)
    cfg = profile(args.profile, seed=args.seed, encoder_kind=args.encoder,
                  use_context=data.has_context, env_id=env_id)
    out = Path(args.out)
    if ((out / "config.json").exists() and not args.overwrite and not args.no_proposal
            and not (out / "proposal" / "config.json").exists()):
        # the model finished and its proposal did not (an interrupted run): resume that
        print(f"{out} holds a trained bundle without its action proposal: training that")
        _train_proposal(data, args.out, args.profile, args.seed, args.quiet, False,
                        args.threads)
        return
    if args.overwrite and args.no_proposal and (out / "proposal").exists():
        import shutil
        shutil.rmtree(out / "proposal")  # it belonged to the model being replaced
    try:
        r = train(data, args.out, cfg, progress=not args.quiet, overwrite=args.overwrite,
                  threads=args.threads, reuse_representation=args.reuse_representation)
    except BundleError as e:
        raise CommandError(str(e)) from None
    per = ", ".join(f"{k} {v:.0f} s" for k, v in r.stage_seconds.items())
    print(f"trained {env_id} ({cfg.profile}, {cfg.encoder_kind}, seed {cfg.seed}) -> "
          f"{args.out}: {per}")
    if not args.no_proposal:  # the action proposal, on the new bundle's latents
        _train_proposal(data, args.out, args.profile, args.seed, args.quiet, args.overwrite,
                        args.threads)


def _train_proposal(data, bundle: str, profile_name: str, seed: int, quiet: bool,
                    overwrite: bool, threads: int | None) -> None:
    from training import BundleError
    from training.config import proposal_profile
    from training.proposal import train_proposal
    try:
        r = train_proposal(data, bundle, proposal_profile(profile_name), seed=seed,
                           progress=not quiet, overwrite=overwrite, threads=threads)
    except (BundleError, FileExistsError) as e:
        raise CommandError(str(e)) from None
    m = r.final_metrics
    print(f"trained the action proposal -> {r.out_dir}: {r.seconds:.0f} s, held-in NLL "
          f"state {m.get('nll_state', float('nan')):.3f}, goal "
          f"{m.get('nll_goal', float('nan')):.3f}")


def cmd_train_proposal(args) -> None:
    from training import as_training_data
    env_id = resolve_env(args.env)
    data = as_training_data(_load_data(args.data, env_id))
    _train_proposal(data, args.model, args.profile, args.seed, args.quiet, args.overwrite,
                    args.threads)


def cmd_train_baseline(args) -> None:
    from training import (
        BundleError,
        as_training_data,
        baseline_profile,
        train_gcbc,
        train_visual_gcbc,
    )
    env_id = resolve_env(args.env)
    ds = _load_data(args.data, env_id)
    data = as_training_data(ds)
    try:
        if args.refit:
            if args.kind != "htm":
                raise UsageError("--refit recalibrates a trained HTM memory (--kind htm); "
                                 f"the {args.kind} baseline has nothing to refit")
            from training.htm import htm_profile, refit_memory
            prof = htm_profile(args.profile)  # the profile's calibration settings, as now
            cal = refit_memory(data, args.model, **{k: getattr(prof, k) for k in (
                "edge_quantile", "calibration_pairs", "prior_components", "prior_frames")})
            print(f"refitted htm for {env_id} -> {args.model}/baselines/htm: "
                  + ", ".join(f"{k} {v:.3g}" for k, v in cal.items()))
            return
        if args.kind == "htm":
            from training.htm import htm_profile, train_htm
            r = train_htm(data, args.model, htm_profile(args.profile), seed=args.seed,
                          progress=not args.quiet, overwrite=args.overwrite,
                          threads=args.threads)
        elif args.kind == "planet":
            from training.planet import planet_profile, train_planet
            r = train_planet(data, ds.states, task_state_distance(env_id), args.model,
                             planet_profile(args.profile), seed=args.seed,
                             progress=not args.quiet, overwrite=args.overwrite,
                             threads=args.threads)
        else:
            cfg = baseline_profile(args.profile, args.kind)
            trainer = train_gcbc if args.kind == "gcbc" else train_visual_gcbc
            r = trainer(data, args.model, cfg, seed=args.seed, progress=not args.quiet,
                        overwrite=args.overwrite, threads=args.threads)
    except (BundleError, FileExistsError) as e:
        raise CommandError(str(e)) from None
    print(f"trained {args.kind} for {env_id} ({args.profile}, seed {args.seed}) -> "
          f"{r.out_dir}: {r.seconds:.0f} s")


def task_state_distance(env_id: str):
    """The task's state distance for batches of true states, (B, S), (B, S) -> (B,): the
    environment's own ``state_distances`` where it has one (Metaworld's hand and objects,
    the cable's segments), else the Euclidean distance of the leading coordinates that a
    goal gives (the block's position, the arm's joints): what decides success
    (``elast_cli.planning.final_distance``)."""
    import numpy as np

    import envs
    env = envs.make(env_id)
    try:
        u = env.unwrapped
        if hasattr(u, "state_distances"):
            return u.state_distances
        k = int(np.asarray(u.sample_task(np.random.default_rng(0), None).goal).shape[-1])
    finally:
        env.close()
    return lambda a, b: np.linalg.norm(np.asarray(a)[..., :k] - np.asarray(b)[..., :k], axis=-1)


def cmd_diagnose(args) -> None:
    import tempfile

    import envs
    from elast_cli.diagnose import diagnose
    env_id = resolve_env(args.env)
    if args.json:
        check_out_file(args.json, "--json")
    model = load_model(env_id, args.model)
    settings = env_settings(env_id, args.env_set)
    env = make_env(env_id, args.env_set, settings)
    try:
        check_trained_dynamics(args.model, env, env_id)
        with tempfile.TemporaryDirectory() as tmp:
            envs.collect(env_id, tmp, episodes=args.episodes, seed=10_000 + args.seed,
                         progress=not args.quiet, env_settings=settings)
            ds = envs.load_dataset(tmp, env_id)
        t0 = time.perf_counter()
        r = diagnose(model, ds, env, tau_t=args.tau_t, seed=args.seed)
    finally:
        env.close()
    out = r.to_dict() | {"model": args.model or "shipped", "held_out_episodes": args.episodes,
                         "seconds": time.perf_counter() - t0}
    if args.json:
        write_json(args.json, out)
    print(json.dumps(out, indent=1))


class OneLineParser(argparse.ArgumentParser):
    """argparse, with a refusal in one line: ``error: <what> (elast CMD -h: usage)``."""

    def error(self, message: str):
        self.exit(2, f"error: {message} ({self.prog} -h shows the usage)\n")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="elast", description=__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = p.add_subparsers(dest="cmd", required=True)
    _add_training_parsers(sub)
    _add_companion_parsers(sub)
    _add_data_tool_parsers(sub)
    from elast_cli import planning, report
    planning.add_parsers(sub)
    report.add_parser(sub)
    return p


def _add_training_parsers(sub) -> None:
    """`elast collect` and `elast train`."""
    c = sub.add_parser("collect", help="collect a random-policy dataset")
    c.add_argument("env")
    c.add_argument("--out", required=True)
    c.add_argument("--episodes", type=count, default=None,
                   help="trajectories (default: appendix Table 4/5 size)")
    c.add_argument("--seed", type=non_negative, default=0)
    c.add_argument("--overwrite", action="store_true")
    c.add_argument("--workers", type=count, default=1,
                   help="processes collecting shards at once, one core each (the same "
                        "dataset, byte for byte, as one process)")
    c.add_argument("--quiet", action="store_true")
    c.add_argument("--env-set", action="append", default=None, metavar="FIELD=VALUE",
                   help=ENV_SET_HELP)
    c.set_defaults(func=cmd_collect)

    t = sub.add_parser("train", help="train encoder, ensemble, density and policy")
    t.add_argument("env")
    t.add_argument("--data", required=True,
                   help="a dataset directory (elast collect), or minari:<dataset id>")
    t.add_argument("--out", required=True)
    t.add_argument("--seed", type=non_negative, default=0)
    t.add_argument("--profile", choices=["quick", "paper"], default="quick")
    t.add_argument("--encoder", choices=["cpc", "vae", "vae_dyn"], default="cpc",
                   help="cpc (ELAST) or a beta-VAE ablation (appendix D.1)")
    t.add_argument("--threads", type=count, default=None)
    t.add_argument("--overwrite", action="store_true")
    t.add_argument("--reuse-representation", metavar="BUNDLE", default=None,
                   help="take the context AE and encoder of BUNDLE (same dataset, same "
                   "representation config) and train only the latents' models; --out may "
                   "be BUNDLE itself with --overwrite")
    t.add_argument("--no-proposal", action="store_true",
                   help="skip the learned action proposal trained after the model "
                        "(elast train-proposal adds it later)")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)


def _add_companion_parsers(sub) -> None:
    """`elast train-proposal` and `elast train-baseline`: models trained beside a bundle."""

    def companion(name: str, help_: str, where: str, func) -> argparse.ArgumentParser:
        """A model trained beside a bundle: its env, data, bundle and training flags."""
        c = sub.add_parser(name, help=help_)
        c.add_argument("env")
        c.add_argument("--data", required=True,
                       help="the bundle's dataset directory (elast collect), or minari:<id>")
        c.add_argument("--model", required=True, help=f"the bundle; stored in {where}")
        c.add_argument("--seed", type=non_negative, default=0)
        c.add_argument("--profile", choices=["quick", "paper"], default="quick")
        c.add_argument("--threads", type=count, default=None)
        c.add_argument("--overwrite", action="store_true")
        c.add_argument("--quiet", action="store_true")
        c.set_defaults(func=func)
        return c

    companion("train-proposal", "train the learned action proposal beside a model bundle "
              "(ELAST's --action-sampler learned)", "BUNDLE/proposal", cmd_train_proposal)
    b = companion("train-baseline", "train a baseline beside a model bundle: GCBC (appendix "
                  "C.3 on its latents, C.7 on images), PlaNet (C.4; LatCo plans on it) or "
                  "HTM (C.6)", "BUNDLE/baselines/KIND", cmd_train_baseline)
    b.add_argument("--kind", choices=["gcbc", "visual_gcbc", "planet", "htm"], required=True)
    b.add_argument("--refit", action="store_true",
                   help="htm only: fit the hallucination prior and calibrate the connectivity "
                        "score again from the trained nets with the profile's current "
                        "calibration settings, without retraining")


def _add_data_tool_parsers(sub) -> None:
    """`elast export-minari` and `elast diagnose`."""
    x = sub.add_parser("export-minari", help="write a dataset as a Minari dataset "
                       "(optional: pip install minari h5py)")
    x.add_argument("env")
    x.add_argument("--data", required=True, help="the dataset directory")
    x.add_argument("--out", required=True, help="the Minari dataset id, e.g. "
                   "elast/BlockS-random-v0")
    x.add_argument("--overwrite", action="store_true")
    x.set_defaults(func=cmd_export_minari)

    d = sub.add_parser("diagnose", help="quality figures on fresh held-out data")
    d.add_argument("env")
    d.add_argument("--model", default=None)
    d.add_argument("--json", default=None)
    d.add_argument("--env-set", action="append", default=None, metavar="FIELD=VALUE",
                   help=ENV_SET_HELP)
    d.add_argument("--seed", type=non_negative, default=0)
    d.add_argument("--episodes", type=count, default=300)
    d.add_argument("--tau-t", type=int, choices=[1, 2, 3, 5], default=2)
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=cmd_diagnose)


def _stop(signum, frame):  # SIGTERM ends a command like Ctrl-C: stop, keep what is done
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Run one `elast` command; returns its exit status. A bad command line is one
    ``error:`` line and status 2, a failure while working one line and status 1, an
    interruption (Ctrl-C, SIGTERM) one line and 130; ``-v`` shows the traceback."""
    parser = build_parser()
    args = parser.parse_args(argv)  # argparse's own refusals: usage, one line, status 2
    setup_logging(args.verbose)
    import threading
    in_main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, _stop) if in_main else None
    try:
        args.func(args)
    except UsageError as e:
        if args.verbose:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except CommandError as e:
        if args.verbose:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if args.verbose:
            raise
        print(f"error: {parser.prog} {args.cmd} interrupted; "
              f"{RESUME_HINT.get(args.cmd, 'nothing was left half-written')}", file=sys.stderr)
        return 130
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - one line for the user; -v for the traceback
        if args.verbose:
            raise
        print(f"error: {_one_line(e)} (elast -v {args.cmd} ... shows the traceback)",
              file=sys.stderr)
        return 1
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, old)
    return 0


#: what an interrupted command left, and how to go on
RESUME_HINT = {
    "collect": "finished shards are kept; rerun the same command to resume",
    "train": "checkpoints are kept; rerun the same command to resume",
    "train-baseline": "checkpoints are kept; rerun the same command to resume",
    "train-proposal": "checkpoints are kept; rerun the same command to resume",
    "report": "finished chunks are kept; rerun the same command to resume",
}


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text if isinstance(e, (ValueError, OSError, RuntimeError)) else (
        f"{type(e).__name__}: {text}")


if __name__ == "__main__":
    sys.exit(main())
