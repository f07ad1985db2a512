"""Shared helpers of the `elast` subcommands: model resolution, quiet start-up."""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

__all__ = ["resolve_env", "short_name", "MODELS_DIR", "default_model_path", "load_model",
           "write_json", "setup_logging"]

#: shipped bundles: models/<ShortName>/ at the repository root (override: ELAST_MODELS)
MODELS_DIR = Path(os.environ.get("ELAST_MODELS", Path(__file__).resolve().parents[1] / "models"))


def resolve_env(name: str) -> str:
    """Full env id for a short name or id; unknown names exit with the known ones listed."""
    import envs
    try:
        return envs.resolve_env_id(name)
    except (KeyError, ValueError) as e:
        raise SystemExit(f"error: {e}") from None


def short_name(env_id: str) -> str:
    """'elast/BlockS-v0' -> 'BlockS'."""
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def default_model_path(env_id: str) -> Path:
    return MODELS_DIR / short_name(env_id)


def load_model(env_id: str, model: str | None):
    """Load ``model`` (a bundle directory) or the shipped default for ``env_id``."""
    from training import BundleError, load_bundle
    path = Path(model) if model else default_model_path(env_id)
    if model is None and not (path / "config.json").exists():
        raise SystemExit(
            f"no model is shipped for {env_id} (looked in {path}); train one:\n"
            f"  elast collect {short_name(env_id)} --out data/{short_name(env_id)}\n"
            f"  elast train {short_name(env_id)} --data data/{short_name(env_id)} "
            f"--out models/{short_name(env_id)}")
    try:
        return load_bundle(path, env_id=env_id)
    except BundleError as e:
        raise SystemExit(f"error: {e}") from None


def write_json(path: str | Path, obj) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=float))
    os.replace(tmp, path)


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
