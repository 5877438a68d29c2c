#!/bin/bash
# Issue 10: the cosine learning-rate decay on the 1M FetchPush mixture (gofar_paper, 3 seeds stacked, bf16 + compile). Resumable.
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
common="task=FetchPush dataset.path=datasets/FetchPush-mix-1M updates=40000 eval.episodes=100 seeds=[0,1,2] progress=false resume=true precision=bf16 compile=true algorithm=gofar_paper"
python -u recipes/train.py $common lr_schedule=cosine run_dir=runs/push_hyp/cosine/seed0 > runs/pnp_hyp/push_cosine.log 2>&1
