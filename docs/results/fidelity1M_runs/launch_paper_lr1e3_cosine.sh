#!/bin/bash
# Issue 10: does the paper profile's later learning on FetchPush come from its learning rate?
# gofar_paper with the public code's actor / value rate (1e-3) and the cosine decay, on both 1M
# mixtures (3 seeds stacked, bf16 + compile). Resumable.
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
mkdir -p runs/paper_lr1e3
common="updates=40000 eval.episodes=100 seeds=[0,1,2] progress=false resume=true precision=bf16 compile=true algorithm=gofar_paper algorithm.lr_actor=1e-3 algorithm.lr_critic=1e-3 lr_schedule=cosine"
python -u recipes/train.py $common task=FetchPush dataset.path=datasets/FetchPush-mix-1M run_dir=runs/paper_lr1e3/FetchPush/seed0 > runs/paper_lr1e3/push.log 2>&1 &
python -u recipes/train.py $common task=FetchPickAndPlace dataset.path=datasets/FetchPickAndPlace-mix-1M run_dir=runs/paper_lr1e3/FetchPickAndPlace/seed0 > runs/paper_lr1e3/pnp.log 2>&1 &
wait
