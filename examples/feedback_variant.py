"""`elast evaluate` with execution feedback's thresholds changed (``FeedbackCfg`` fields),
to measure them on validation cases before any becomes a task's default (docs/PLANNER.md,
"Defaults checked on validation cases"):

    MUJOCO_GL=egl python examples/feedback_variant.py radius=0.75 -- PlanarArm \\
        --first-case 1000 --cases 40 --json out.json

Everything after ``--`` is passed to `elast evaluate`; each FIELD=VALUE before it replaces
that field of the task's FeedbackCfg (docs/PLANNER.md, "Execution feedback"). The JSON
records the feedback used (``planner_cfg.mpc_feedback``) and this command.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import elast_cli.planning as planning
from elast_cli.common import write_json
from elast_cli.main import main
from elast_ompl.feedback import FeedbackCfg

FIELDS = tuple(f.name for f in dataclasses.fields(FeedbackCfg))


def parse(items: list[str]) -> dict:
    """FIELD=VALUE items -> FeedbackCfg overrides, checked as FeedbackCfg checks them."""
    out = {}
    for item in items:
        key, _, raw = item.partition("=")
        if key not in FIELDS or not raw:
            raise SystemExit(f"error: {item!r}: give FIELD=VALUE with FIELD one of "
                             f"{', '.join(FIELDS)}")
        try:
            out[key] = int(raw) if key == "max_records" else float(raw)
        except ValueError:
            raise SystemExit(f"error: {item!r}: {key} needs a number") from None
    try:
        FeedbackCfg(**out)  # a value FeedbackCfg refuses, before any model is loaded
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    return out


def run(argv: list[str]) -> int:
    if "--" not in argv:
        raise SystemExit("usage: feedback_variant.py FIELD=VALUE... -- ENV [elast evaluate flags]")
    cut = argv.index("--")
    over = parse(argv[:cut])
    base = planning.mpc_cfg

    def with_feedback(*a, **k):
        m = base(*a, **k)
        if m.feedback is None:
            raise SystemExit("error: the task runs without execution feedback; add --feedback on")
        return dataclasses.replace(m, feedback=dataclasses.replace(m.feedback, **over))

    planning.mpc_cfg = with_feedback
    rest = argv[cut + 1:]
    rc = main(["evaluate", *rest])
    if rc == 0 and "--json" in rest:  # the JSON names this command, not `elast evaluate`
        path = Path(rest[rest.index("--json") + 1])
        d = json.loads(path.read_text())
        d["command"] = "python examples/feedback_variant.py " + " ".join(argv)
        write_json(path, d)
    return rc


if __name__ == "__main__":
    raise SystemExit(run(sys.argv[1:]))
