#!/bin/bash
# Issue 10: the public-code profile (gofar) with the cosine learning-rate decay on both 1M mixtures (3 seeds stacked, bf16 + compile). Resumable.
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
common="updates=40000 eval.episodes=100 seeds=[0,1,2] progress=false resume=true precision=bf16 compile=true algorithm=gofar lr_schedule=cosine"
python -u recipes/train.py $common task=FetchPush dataset.path=datasets/FetchPush-mix-1M run_dir=runs/gofar_cosine/FetchPush/seed0 > runs/pnp_hyp/gofar_cosine_push.log 2>&1 &
python -u recipes/train.py $common task=FetchPickAndPlace dataset.path=datasets/FetchPickAndPlace-mix-1M run_dir=runs/gofar_cosine/FetchPickAndPlace/seed0 > runs/pnp_hyp/gofar_cosine_pnp.log 2>&1 &
wait
