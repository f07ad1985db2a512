#!/usr/bin/env bash
# Re-checks, on validation cases (case seeds 1000-1049, never the test cases 0-99), the
# block rows' defaults that earlier sessions chose by looking at test-case outcomes:
# edge_replay_tol (BlockS), n_iter 10000 (BlockAsym), execution feedback (BlockParam) and
# the context glimpse (BlockParam8). Each run is skipped if its JSON exists (resumable).
#   bash examples/validation_checks.sh        # about 10 min of one core here
# Results: results/validation/*.json; docs/PLANNER.md tables them.
cd "$(dirname "$0")/.."
V=results/validation
run() { local name=$1; shift; [ -f $V/$name.json ] || MUJOCO_GL=egl .venv/bin/elast evaluate "$@" --first-case 1000 --cases 50 --quiet --json $V/$name.json; }
run BlockS-hard_elast BlockS --difficulty hard
run BlockS-hard_elast_replaytol-none BlockS --difficulty hard --edge-replay-tol none
run BlockAsym_elast BlockAsym
run BlockAsym_elast_n_iter5000 BlockAsym --n-iter 5000
run BlockParam_elast BlockParam
run BlockParam_elast_feedback-off BlockParam --feedback off
run BlockParam8_elast BlockParam8
run BlockParam8_elast_noglimpse BlockParam8 --model models/BlockParam8_noglimpse
