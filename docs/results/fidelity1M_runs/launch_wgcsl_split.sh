#!/bin/bash
# WGCSL on both 1M mixtures, one process per seed (what ran from 16:40 on, to share the two cores:
# the seeds-in-turn processes of launch_wgcsl.sh / launch_pnp.sh were stopped and each seed resumed
# from its last checkpoint; resuming is exact). fp32, 40k updates, 100 evaluation episodes every 2500.
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
for task in FetchPush FetchPickAndPlace; do
  for seed in 0 1 2; do
    python recipes/train.py algorithm=wgcsl task=$task dataset.path=datasets/$task-mix-1M updates=40000 \
      eval.episodes=100 seed=$seed progress=false resume=true \
      run_dir=runs/fidelity1M/$task/wgcsl/seed$seed > runs/fidelity1M/wgcsl_${task}_seed$seed.log 2>&1 &
  done
done
wait
