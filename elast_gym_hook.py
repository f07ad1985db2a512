"""Registers the elast environments with gymnasium when gymnasium is first imported, so
``gymnasium.make("elast/BlockS-v0")`` works without ``import envs`` first.

gymnasium 1.x has no plugin entry points: a package's ids exist only once the package is
imported. This module is imported at interpreter start by ``elast_gym_hook.pth`` (installed
beside it in site-packages) and does nothing but put a finder on ``sys.meta_path``. When
``gymnasium`` itself is imported, the finder lets the real import run and then imports
``envs``, whose import registers every ``elast/...`` id (without pybullet or mujoco: the
environment classes load when made). Nothing else is imported at start.

Set ``ELAST_NO_GYM_HOOK=1`` to turn the hook off. A failure to import ``envs`` never breaks
the user's ``import gymnasium``: it is reported as a warning.
"""

from __future__ import annotations

import os
import sys

_TARGET = "gymnasium"


class _RegisterAfterGymnasium:
    """A meta path finder and loader (the protocols, without importing importlib's ABCs at
    start): finds ``gymnasium`` through the other finders, runs its loader, then imports envs."""

    def __init__(self) -> None:
        self._real = None

    def find_spec(self, fullname, path, target=None):
        if fullname != _TARGET or self._real is not None:
            return None
        import importlib.util
        sys.meta_path.remove(self)  # one shot: the rest of the import is ordinary
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        self._real = spec.loader
        spec.loader = self
        return spec

    def create_module(self, spec):
        return self._real.create_module(spec)

    def exec_module(self, module) -> None:
        self._real.exec_module(module)
        try:
            import envs  # noqa: F401  (registers the elast/... ids)
        except Exception as e:  # never break the user's import of gymnasium
            import warnings
            warnings.warn(f"elast environments not registered with gymnasium: {e}",
                          stacklevel=2)


def install() -> None:
    """Put the finder on ``sys.meta_path`` unless gymnasium is already imported (then import
    envs now) or ``ELAST_NO_GYM_HOOK`` is set."""
    if os.environ.get("ELAST_NO_GYM_HOOK"):
        return
    if _TARGET in sys.modules:
        try:
            import envs  # noqa: F401
        except Exception:
            pass
        return
    if not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterGymnasium())
