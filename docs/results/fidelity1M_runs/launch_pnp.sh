#!/bin/bash
# Issue 10 benchmark on the 1M FetchPickAndPlace mixture: gofar and gofar_paper (3 seeds stacked in one
# process each, bf16 + compile as on FetchPush), and WGCSL (fp32, seeds in turn), all three at once. 40k updates, 100 evaluation episodes every 2500. Resumable: run it again.
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
while [ ! -f datasets/FetchPickAndPlace-mix-1M/metadata.json ]; do sleep 20; done
common="task=FetchPickAndPlace dataset.path=datasets/FetchPickAndPlace-mix-1M updates=40000 eval.episodes=100 seeds=[0,1,2] progress=false resume=true"
python recipes/train.py algorithm=gofar_paper $common precision=bf16 compile=true run_dir=runs/fidelity1M/FetchPickAndPlace/gofar_paper/seed0 > runs/fidelity1M/pnp_gofar_paper.log 2>&1 &
python recipes/train.py algorithm=gofar $common precision=bf16 compile=true run_dir=runs/fidelity1M/FetchPickAndPlace/gofar/seed0 > runs/fidelity1M/pnp_gofar.log 2>&1 &
python recipes/train.py algorithm=wgcsl $common run_dir=runs/fidelity1M/FetchPickAndPlace/wgcsl/seed0 > runs/fidelity1M/pnp_wgcsl.log 2>&1 &
wait
