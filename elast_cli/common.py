"""Shared helpers of the `elast` subcommands: model resolution, quiet start-up."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sys
from pathlib import Path

# the one short name of an environment (``envs.short_name``: "elast/BlockS-v0" -> "BlockS");
# envs imports neither torch nor the simulators, so the parser still starts without them
from envs import short_name

# shipped bundles, models/<ShortName>/ at the repository root (override: ELAST_MODELS);
# training.paths imports without torch, so the parser still starts without it
from training.paths import MODELS_DIR

__all__ = ["resolve_env", "MODELS_DIR", "default_model_path", "load_model",
           "write_json", "bundle_sha", "setup_logging", "UsageError", "CommandError", "count",
           "non_negative", "seconds", "check_out_dir", "check_out_file", "check_difficulty"]


class UsageError(Exception):
    """A command line that cannot mean anything: `elast` prints ``error: <message>`` and
    exits with status 2 before any work starts (a failure while working exits with 1)."""


class CommandError(Exception):
    """A failure while working (a missing or damaged file, say): `elast` prints
    ``error: <message>`` and exits with status 1."""


def resolve_env(name: str) -> str:
    """Full env id for a short name or id; an unknown name is a UsageError listing the
    known ones."""
    import envs
    try:
        return envs.resolve_env_id(name)
    except (KeyError, ValueError) as e:
        raise UsageError(str(e)) from None


# --- argparse types: a bad value is refused by the parser (exit 2) naming the flag -------
def _int(text: str) -> int:
    import argparse
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def count(text: str) -> int:
    """An argparse type: an integer >= 1 (cases, episodes, runs, iterations)."""
    import argparse
    n = _int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def non_negative(text: str) -> int:
    """An argparse type: an integer >= 0 (seeds, case indices)."""
    import argparse
    n = _int(text)
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {n}")
    return n


def _float(text: str) -> float:
    import argparse
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def positive_float(text: str) -> float:
    """An argparse type: a positive, finite number (seconds, a distance in d_avg)."""
    import argparse
    v = _float(text)
    if not 0.0 < v < float("inf"):
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
    return v


#: an argparse type for time limits: positive and finite
seconds = positive_float


def non_negative_float(text: str) -> float:
    """An argparse type: a finite number >= 0 (a cost weight)."""
    import argparse
    v = _float(text)
    if not 0.0 <= v < float("inf"):
        raise argparse.ArgumentTypeError(f"must be >= 0 and finite, got {text}")
    return v


def unit_interval(text: str) -> float:
    """An argparse type: a number in [0, 1] (a fraction)."""
    import argparse
    v = _float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1], got {text}")
    return v


ENV_SET_HELP = ("FIELD=VALUE: an environment setting other than the default (repeatable; "
                "e.g. draw_gradient=true for Cable): data collected so, and models trained "
                "on it, plan only in an environment made with the same settings")


def _env_value(env_id: str, key: str, raw: str, default):
    """A ``--env-set`` VALUE as the type of the setting's default (true/false for a flag;
    a number; None where the default is None and VALUE is "none"), or a CommandError."""
    name = short_name(env_id)
    text = raw.strip()
    if isinstance(default, bool):
        if text.lower() in ("true", "1", "yes", "on"):
            return True
        if text.lower() in ("false", "0", "no", "off"):
            return False
        raise CommandError(f"--env-set {key}={raw}: {name}'s {key} is true or false")
    if text.lower() in ("none", "null"):
        return None
    try:
        if isinstance(default, int):
            return int(text)
        if isinstance(default, float) or default is None:
            return float(text)
    except ValueError:
        kind = "an integer" if isinstance(default, int) else "a number"
        raise CommandError(f"--env-set {key}={raw}: {name}'s {key} is {kind} "
                           f"(default {default!r})") from None
    if isinstance(default, str):
        return text
    raise CommandError(f"--env-set {key}: {name}'s {key} ({type(default).__name__}) is not "
                       "a setting --env-set can change; change it in Python "
                       f"(envs.make({name!r}, {key}=...))")


def env_settings(env_id: str, items) -> dict:
    """``--env-set FIELD=VALUE`` items as environment keyword arguments, each VALUE read as
    the type of the field's default; a field the environment's config lacks, or a VALUE
    that does not read as its type, is a CommandError that says what there is."""
    if not items:
        return {}
    import envs
    env = envs.make(env_id)
    try:
        cfg = getattr(env.unwrapped, "cfg", None)
    finally:
        env.close()
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)} \
        if dataclasses.is_dataclass(cfg) else {}
    out: dict = {}
    for item in items:
        key, eq, raw = str(item).partition("=")
        if not eq or not key:
            raise CommandError(f"--env-set takes FIELD=VALUE, got {item!r}")
        if key not in fields:
            raise CommandError(f"--env-set {key}: {short_name(env_id)} has no such setting; "
                               f"its settings: {', '.join(sorted(fields))}")
        out[key] = _env_value(env_id, key, raw, fields[key])
    return out


def make_env(env_id: str, items=(), settings: dict | None = None):
    """``envs.make`` with ``--env-set`` items (``env_settings``, or ``settings``, what it
    gave for them); a value the environment refuses is a CommandError."""
    import envs
    kwargs = env_settings(env_id, items) if settings is None else settings
    try:
        return envs.make(env_id, **kwargs)
    except (TypeError, ValueError) as e:
        if not kwargs:
            raise
        raise CommandError(f"--env-set {' '.join(items)}: {short_name(env_id)} refused "
                           f"these settings: {e}") from None


def check_out_dir(path: str | Path, flag: str) -> Path:
    """A directory to write into: refused if it is an existing file or cannot be made
    (checked before any work, so nothing finished is lost at the end)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {p}: is a file, not a directory; give a directory path")
    _check_writable(p if p.exists() else _existing_parent(p), flag, p)
    return p


def check_out_file(path: str | Path, flag: str) -> Path:
    """A file to write: refused if it is an existing directory or its folder cannot be
    made or written."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{flag} {p}: is a directory; give a file path (e.g. {p}/out.json)")
    parent = p.parent if p.parent.exists() else _existing_parent(p.parent)
    if not parent.is_dir():
        raise UsageError(f"{flag} {p}: {parent} is a file, not a directory")
    _check_writable(parent, flag, p)
    return p


def _existing_parent(p: Path) -> Path:
    p = p.absolute()
    while not p.exists():
        p = p.parent
    return p


def _check_writable(existing: Path, flag: str, target: Path) -> None:
    if existing.is_dir() and not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {target}: {existing} is not writable; choose another path")
    if not existing.is_dir():
        raise UsageError(f"{flag} {target}: {existing} is a file, not a directory")


def check_difficulty(env_id: str, difficulty: str | None) -> str | None:
    """``difficulty`` in lower case if the environment has it (None: its default);
    otherwise a UsageError naming the environment's difficulties."""
    if difficulty is None:
        return None
    import envs
    known = envs.difficulties(env_id)
    d = difficulty.strip().lower()
    if d not in known:
        raise UsageError(f"--difficulty {difficulty!r}: {short_name(env_id)} has "
                         f"{', '.join(known)}")
    return d


def default_model_path(env_id: str) -> Path:
    return MODELS_DIR / short_name(env_id)


def load_model(env_id: str, model: str | None, action_sampler: str | None = None,
               sampler_given: bool = True):
    """Load ``model`` (a bundle directory) or the shipped default for ``env_id``; with a
    learned ``action_sampler``, refuse a model without its action proposal now, before
    any episode runs (``sampler_given``: it came from ``--action-sampler``, else from the
    task's defaults)."""
    from training import BundleError, load_bundle
    path = Path(model) if model else default_model_path(env_id)
    if model is None and not (path / "config.json").exists():
        raise CommandError(
            f"no model is shipped for {env_id} (looked in {path}); train one: "
            f"elast collect {short_name(env_id)} --out data/{short_name(env_id)} && "
            f"elast train {short_name(env_id)} --data data/{short_name(env_id)} "
            f"--out models/{short_name(env_id)}")
    try:
        loaded = load_bundle(path, env_id=env_id)
    except BundleError as e:
        raise CommandError(str(e)) from None
    if action_sampler not in (None, "uniform"):
        from elast_ompl.planner.actions import check_proposal
        try:
            check_proposal(loaded, action_sampler)
        except ValueError as e:
            if sampler_given:
                raise CommandError(f"--action-sampler {action_sampler}: {path}: {e}") from None
            raise CommandError(
                f"{short_name(env_id)} plans with the {action_sampler} action sampler by "
                f"default (docs/PLANNER.md): {path}: {e}; or pass --action-sampler "
                "uniform") from None
    return loaded


def check_trained_dynamics(model: str | Path | None, env, env_id: str) -> None:
    """Refuse a model (a bundle directory; None: the shipped one) whose training data came
    from other settings of ``env`` (its fingerprint's ``env_cfg``, read with
    ``envs.base.settings_differ``; the data policy aside): a Metaworld model trained with
    the lagging hand (``track_substeps`` 0) plans nothing useful for the tracking hand.
    Bundles from before fingerprints held the config pass."""
    path = Path(model) if model else default_model_path(env_id)
    try:
        trained = json.loads((path / "fingerprint.json").read_text()).get("env_cfg")
    except (OSError, ValueError, AttributeError):
        return
    cfg = getattr(getattr(env, "unwrapped", env), "cfg", None)
    if not trained or cfg is None or not dataclasses.is_dataclass(cfg):
        return
    from envs.base import setting_value, settings_differ
    now = json.loads(json.dumps(dataclasses.asdict(cfg)))
    diff = settings_differ(trained, now, ignore=("data_policy",))
    if diff:
        was = ", ".join(f"{k}={setting_value(trained, k)!r}" for k in diff)
        has = ", ".join(f"{k}={setting_value(now, k)!r}" for k in diff)
        name = short_name(env_id)
        flags = " ".join(f"--env-set {k}={setting_value(trained, k)}" for k in diff
                         if "." not in k)
        hint = f", or plan in its environment ({flags})" if flags else ""
        raise CommandError(f"{path} was trained on data collected with {was}; this "
                           f"environment has {has}: collect and train again for these settings "
                           f"(elast collect {name} --out DIR, then elast train {name} --data DIR "
                           f"--out MODEL){hint}")


def bundle_sha(path: str | Path) -> str | None:
    """The ``weights_sha256`` of a bundle's (or baseline's) config.json; None if unreadable."""
    try:
        return json.loads((Path(path) / "config.json").read_text())["weights_sha256"]
    except (OSError, KeyError, ValueError, TypeError):
        return None


def write_json(path: str | Path, obj) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=float))
    os.replace(tmp, path)


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
