#!/usr/bin/env bash
# Defaults chosen by looking at outcomes are chosen on validation cases (case seeds 1000 and
# above), never on the test cases 0-99. This script reruns those choices:
#   bash examples/validation_checks.sh block       # the block rows' earlier choices, ~10 min
#   bash examples/validation_checks.sh planararm   # PlanarArm's n_iter and feedback
# block: edge_replay_tol (BlockS), n_iter 10000 (BlockAsym), execution feedback
# (BlockParam), the context glimpse (BlockParam8), 50 cases each (case seeds 1000-1049).
# planararm: n_iter 5000 (Table 3) / 10000 / 20000 and feedback off / on, 20 cases each
# (case seeds 1000-1019), on the shipped model.
# Each run is skipped if its JSON exists (rerun to resume). Results: results/validation/;
# docs/PLANNER.md tables them.
set -u
cd "$(dirname "$0")/.."
V=results/validation
run() {  # run NAME CASES ARGS...: elast evaluate ARGS on validation cases -> $V/NAME.json
  local name=$1 cases=$2; shift 2
  [ -f "$V/$name.json" ] || MUJOCO_GL=egl .venv/bin/elast evaluate "$@" --first-case 1000 \
    --cases "$cases" --quiet --json "$V/$name.json"
}
case "${1:-block}" in
  block)
    run BlockS-hard_elast 50 BlockS --difficulty hard
    run BlockS-hard_elast_replaytol-none 50 BlockS --difficulty hard --edge-replay-tol none
    run BlockAsym_elast 50 BlockAsym
    run BlockAsym_elast_n_iter5000 50 BlockAsym --n-iter 5000
    run BlockParam_elast 50 BlockParam
    run BlockParam_elast_feedback-off 50 BlockParam --feedback off
    run BlockParam8_elast 50 BlockParam8
    run BlockParam8_elast_noglimpse 50 BlockParam8 --model models/BlockParam8_noglimpse
    ;;
  planararm)
    for n in 5000 10000 20000; do
      for fb in off on; do
        run "PlanarArm_elast_n_iter${n}_feedback-${fb}" 20 PlanarArm --n-iter "$n" --feedback "$fb"
      done
    done
    ;;
  *) echo "usage: $0 block|planararm" >&2; exit 2 ;;
esac
