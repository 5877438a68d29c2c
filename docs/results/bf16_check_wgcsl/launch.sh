#!/bin/bash
# Issue 11: the bf16 full-length check for WGCSL (TensorDict path): FetchPush 1M mixture, 3 seeds, 20k updates,
# against the fp32 WGCSL runs of the fidelity benchmark (docs/results/fidelity1M_runs/FetchPush/wgcsl). Resumable.
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
common="algorithm=wgcsl task=FetchPush dataset.path=datasets/FetchPush-mix-1M updates=20000 eval.episodes=100 progress=false resume=true precision=bf16"
for s in 0 1 2; do
  python -u recipes/train.py $common seed=$s run_dir=runs/bf16_wgcsl/FetchPush/wgcsl/seed$s > runs/bf16_wgcsl/seed$s.log 2>&1 &
done
wait
