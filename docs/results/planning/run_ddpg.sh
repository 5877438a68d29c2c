#!/bin/bash
# DDPG+HER narrow-goal low levels (3 seeds) and action-scale-0.5 ones (2 seeds) under the shared planners;
# the two schedules run side by side (each evaluates the low levels alone too: same episodes, same numbers)
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
export OMP_NUM_THREADS=1
low="runs/planning/low_push_r0.1_s0.pt runs/planning/low_push_r0.1_s1.pt runs/planning/low_push_r0.1_s2.pt"
tlow="runs/planning/low_push_r0.1_a0.5_s0.pt runs/planning/low_push_r0.1_a0.5_s1.pt"
common="--dataset datasets/FetchPush-mix-1M --low $low --transfer-low $tlow --transfer-task FetchPush[action_scale=0.5] --planner-dir runs/planning/planners --planner-updates 10000 --episodes 100 --no-progress"
python recipes/plan_transfer.py $common --out runs/planning/ddpg_paper --gif-episodes 0 > runs/planning/ddpg_paper.log 2>&1 &
python recipes/plan_transfer.py $common --max-step 0.08 --advance reached --max-hold 20 --out runs/planning/ddpg_reached --gif-episodes 3 > runs/planning/ddpg_reached.log 2>&1 &
wait
# a third setting, tried after the 20-step results (same episodes): subgoals held up to 40 steps
mkdir -p runs/planning/ddpg_reached_hold40/evals && cp runs/planning/ddpg_reached/evals/low*.json runs/planning/ddpg_reached/evals/transfer_low_*.json runs/planning/ddpg_reached_hold40/evals/
python recipes/plan_transfer.py $common --max-step 0.08 --advance reached --max-hold 40 --out runs/planning/ddpg_reached_hold40 --gif-episodes 0
