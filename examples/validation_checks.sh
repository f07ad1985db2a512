#!/usr/bin/env bash
# Defaults chosen by looking at outcomes are chosen on validation cases (case seeds 1000 and
# above), never on the test cases 0-99. This script reruns those choices:
#   bash examples/validation_checks.sh block       # the block rows' earlier choices, ~10 min
#   bash examples/validation_checks.sh planararm   # PlanarArm's n_iter and feedback
#   bash examples/validation_checks.sh planararm-budget   # its n_iter again, 80 cases, ~40 min
#   bash examples/validation_checks.sh planararm-executor # its executor, 80 cases, ~15 min
#   bash examples/validation_checks.sh button      # Button's executor, replans, step cost
# block: edge_replay_tol (BlockS), n_iter 10000 (BlockAsym), execution feedback
# (BlockParam), the context glimpse (BlockParam8), 50 cases each (case seeds 1000-1049).
# planararm: n_iter 5000 (Table 3) / 10000 / 20000 and feedback off / on, 20 cases each
# (case seeds 1000-1019), on the shipped model.
# planararm-budget: the shipped model's n_iter (5000 / 10000 / 20000 / 40000), step cost,
# replan interval, held expansions and tau_t on cases 1000-1039 (n_iter 5000 and 10000,
# and 10000 with step cost 1, on 1040-1079 too), and execution feedback's thresholds at
# n_iter 5000 (examples/feedback_variant.py); results in results/validation/planararm_budget/.
# planararm and planararm-budget ran with the policy executor, PlanarArm's default then, so
# their commands name it (--executor policy).
# planararm-executor: the policy executor's shortcut (8, 16) and the progress executor's
# tube and window on cases 1000-1039, the chosen pair on 1040-1079 too; results in
# results/validation/planararm_executor/.
# button: the plan and progress executors on cases 1040-1159 (progress on 1000-1039 too),
# replanning every 10 steps on 1000-1079 and step cost 3 on 1000-1039, on the shipped model;
# results in results/validation/metaworld_executor/, button_replan/, button_step_cost/.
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
        run "PlanarArm_elast_n_iter${n}_feedback-${fb}" 20 PlanarArm --n-iter "$n" \
          --feedback "$fb" --executor policy
      done
    done
    ;;
  planararm-budget)
    B=$V/planararm_budget
    arm() {  # arm NAME FIRST FLAGS...: 40 PlanarArm cases from FIRST
      local name=$1 first=$2; shift 2
      [ -f "$B/$name.json" ] || MUJOCO_GL=egl .venv/bin/elast evaluate PlanarArm "$@" \
        --executor policy --first-case "$first" --cases 40 --quiet --json "$B/$name.json"
    }
    for n in 5000 10000 20000 40000; do arm "PlanarArm_n${n}_1000" 1000 --n-iter "$n"; done
    arm PlanarArm_n5000_1040 1040 --n-iter 5000
    arm PlanarArm_n10000_1040 1040 --n-iter 10000
    arm PlanarArm_n10000_stepcost1_1000 1000 --n-iter 10000 --step-cost 1
    arm PlanarArm_n10000_stepcost1_1040 1040 --n-iter 10000 --step-cost 1
    arm PlanarArm_n10000_stepcost0.3_1000 1000 --n-iter 10000 --step-cost 0.3
    arm PlanarArm_n10000_replan10_1000 1000 --n-iter 10000 --n-replan 10
    arm PlanarArm_n10000_duration2_1000 1000 --n-iter 10000 --control-duration 2
    arm PlanarArm_n10000_taut1_1000 1000 --n-iter 10000 --tau-t 1
    for fb in radius=0.75 max_progress=0.15 min_predicted=1.0 cos_min=0.8; do
      tag=$(echo "$fb" | sed 's/_//; s/=//')
      f="$B/PlanarArm_n5000_fb-${tag}_1000.json"
      [ -f "$f" ] || MUJOCO_GL=egl .venv/bin/python examples/feedback_variant.py "$fb" -- \
        PlanarArm --n-iter 5000 --executor policy --first-case 1000 --cases 40 --quiet \
        --json "$f"
    done
    ;;
  planararm-executor)
    X=$V/planararm_executor
    arm() {  # arm NAME FIRST FLAGS...: 40 PlanarArm cases from FIRST
      local name=$1 first=$2; shift 2
      [ -f "$X/$name.json" ] || .venv/bin/elast evaluate PlanarArm "$@" \
        --first-case "$first" --cases 40 --quiet --json "$X/$name.json"
    }
    for sc in 8 16; do arm "PlanarArm_shortcut${sc}_1000" 1000 --executor policy --shortcut "$sc"; done
    for first in 1000 1040; do arm "PlanarArm_progress_$first" "$first" --executor progress; done
    for tw in "0.6 4" "0.6 8" "1.0 4" "1.0 12" "1.5 8" "1.5 12" "2.0 8"; do
      set -- $tw
      arm "PlanarArm_progress_tube${1}_window${2}_1000" 1000 --executor progress \
        --progress-tube "$1" --progress-window "$2"
    done
    ;;
  button)
    but() {  # but DIR/NAME FIRST CASES FLAGS...: Button cases from FIRST
      local name=$1 first=$2 cases=$3; shift 3
      mkdir -p "$V/$(dirname "$name")"
      [ -f "$V/$name.json" ] || MUJOCO_GL=egl .venv/bin/elast evaluate Button "$@" \
        --first-case "$first" --cases "$cases" --quiet --json "$V/$name.json"
    }
    but metaworld_executor/Button_progress_1000 1000 40 --executor progress
    but metaworld_executor/Button_plan_1040 1040 40
    but metaworld_executor/Button_progress_1040 1040 40 --executor progress
    but metaworld_executor/Button_plan_1080 1080 80
    but metaworld_executor/Button_progress_1080 1080 80 --executor progress
    but button_replan/Button_nrep10_1000 1000 80 --n-replan 10
    but button_step_cost/Button_stepcost3_1000 1000 40 --step-cost 3
    ;;
  *) echo "usage: $0 block|planararm|planararm-budget|planararm-executor|button" >&2; exit 2 ;;
esac
