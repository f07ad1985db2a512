"""Where the repository keeps what it ships and what its commands make: the one place these
paths are defined.

A source checkout's root holds ``models/`` (the shipped bundles, ``models/<ShortName>``;
``ELAST_MODELS`` moves them), ``data/`` (the collected datasets; ``ELAST_DATA``),
``results/`` (evaluation results, the report's grid), ``runs/`` (scratch runs) and
``docs/`` (the documentation; the report writes ``docs/RESULTS.md``).

Pure ``pathlib``: ``training`` loads its other names on first use, so importing this module
imports no torch (the `elast` command's parser reads it).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["REPO_ROOT", "MODELS_DIR", "DATA_DIR", "RESULTS_DIR", "RUNS_DIR", "DOCS_DIR"]

#: the checkout's root (the directory above the ``training`` package)
REPO_ROOT = Path(__file__).resolve().parents[1]
#: the shipped bundles, ``models/<ShortName>/`` (override: ``ELAST_MODELS``)
MODELS_DIR = Path(os.environ.get("ELAST_MODELS", REPO_ROOT / "models"))
#: the datasets, ``data/<ShortName>/`` (override: ``ELAST_DATA``)
DATA_DIR = Path(os.environ.get("ELAST_DATA", REPO_ROOT / "data"))
RESULTS_DIR = REPO_ROOT / "results"
RUNS_DIR = REPO_ROOT / "runs"
DOCS_DIR = REPO_ROOT / "docs"
