#!/bin/bash
# the reach-limited scripted stand-in low level: planners (shared), paper schedule, then the extension
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
export OMP_NUM_THREADS=1
common="--dataset datasets/FetchPush-mix-1M --scripted-reach 0.1 --seeds 0 1 2 --transfer-task FetchPush[action_scale=0.5] --planner-dir runs/planning/planners --planner-updates 10000 --episodes 100 --no-progress"
python recipes/plan_transfer.py $common --out runs/planning/scripted_paper --gif-episodes 3
python recipes/plan_transfer.py $common --max-step 0.08 --advance reached --max-hold 20 --out runs/planning/scripted_reached --gif-episodes 3
# a third setting, tried after the 20-step results (same episodes): subgoals held up to 40 steps
mkdir -p runs/planning/scripted_reached_hold40/evals && cp runs/planning/scripted_reached/evals/low*.json runs/planning/scripted_reached/evals/transfer_low_*.json runs/planning/scripted_reached_hold40/evals/
python recipes/plan_transfer.py $common --max-step 0.08 --advance reached --max-hold 40 --out runs/planning/scripted_reached_hold40 --gif-episodes 0
