#!/bin/bash
# Issue 10: late-collapse hypotheses on the 1M FetchPickAndPlace mixture (gofar_paper, 3 seeds stacked, bf16 + compile). Resumable.
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
common="task=FetchPickAndPlace dataset.path=datasets/FetchPickAndPlace-mix-1M updates=40000 eval.episodes=100 seeds=[0,1,2] progress=false resume=true precision=bf16 compile=true algorithm=gofar_paper"
python -u recipes/train.py $common lr_schedule=cosine run_dir=runs/pnp_hyp/cosine/seed0 > runs/pnp_hyp/cosine.log 2>&1 &
python -u recipes/train.py $common algorithm.discriminator_schedule=cycle run_dir=runs/pnp_hyp/cycle/seed0 > runs/pnp_hyp/cycle.log 2>&1 &
wait
