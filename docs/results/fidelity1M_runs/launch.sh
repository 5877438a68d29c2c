#!/bin/bash
# Issue 10 benchmark on the 1M FetchPush mixture: gofar and gofar_paper, 3 seeds each stacked in one
# process (bf16 + compile: checked within noise of fp32 on the 300k data, docs/performance.md#bf16),
# 40k updates, 100 evaluation episodes every 2500. Resumable: run it again to continue.
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
common="task=FetchPush dataset.path=datasets/FetchPush-mix-1M updates=40000 eval.episodes=100 seeds=[0,1,2] precision=bf16 compile=true progress=false resume=true"
python recipes/train.py algorithm=gofar $common run_dir=runs/fidelity1M/FetchPush/gofar/seed0 > runs/fidelity1M/gofar.log 2>&1 &
python recipes/train.py algorithm=gofar_paper $common run_dir=runs/fidelity1M/FetchPush/gofar_paper/seed0 > runs/fidelity1M/gofar_paper.log 2>&1 &
wait
