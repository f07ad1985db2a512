#!/usr/bin/env bash
# One task's model end to end, each step skipped if its output exists (rerun to resume):
#   bash examples/task_lane.sh TASK [SEED] [THREADS]
# 1. the task's default dataset (elast collect) in data/TASK
# 2. the quick-profile model, training seed SEED, in models/TASK (models/TASK_sSEED)
# 3. for seed 0: elast diagnose -> results/diagnose_TASK.json, and 20 validation cases
#    (case seeds 1000-1019) -> results/validation/TASK_elast.json
# The test cases 0-99 are run by `elast report` (the grid), not here.
set -eu
cd "$(dirname "$0")/.."
task=$1 seed=${2:-0} threads=${3:-1}
export MUJOCO_GL=${MUJOCO_GL:-egl}
E=.venv/bin/elast
model=models/$task
[ "$seed" = 0 ] || model=models/${task}_s$seed
grep -q '"complete": true' "data/$task/meta.json" 2>/dev/null || $E collect "$task" --out "data/$task"
[ -f "$model/weights.pt" ] || $E train "$task" --data "data/$task" --out "$model" --seed "$seed" \
  --threads "$threads"
if [ "$seed" = 0 ]; then
  [ -f "results/diagnose_$task.json" ] || $E diagnose "$task" --model "$model" \
    --json "results/diagnose_$task.json"
  [ -f "results/validation/${task}_elast.json" ] || $E evaluate "$task" --model "$model" \
    --first-case 1000 --cases 20 --quiet --json "results/validation/${task}_elast.json"
fi
