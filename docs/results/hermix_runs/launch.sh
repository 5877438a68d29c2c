#!/bin/bash
# Issue 33 item 4 on FetchPush: the comparison's five methods on the DDPG+HER-expert mixture
# (100k transitions of the trained expert, deterministic, + the same 900k random transitions
# as datasets/FetchPush-mix-1M), at the comparison's budget (docs/results/runs/launch_main.sh:
# 40k updates, batch 512, eval every 2,000 updates on 20 episodes, 100 final episodes, cosine
# lr, each method's paper HER rate), in bf16 + compile (the bf16 checks of docs/performance.md;
# a compiled step is the eager one to float rounding, tests/test_golden_traces.py).
# Resumable: run it again and finished runs are skipped. SEEDS="0 1 2" (default "0").
#   STAGE=dataset  collect datasets/FetchPush-hermix-1M (sha256 in docs/results.md)
#   STAGE=train    the five methods (AM first: the longest), one seed per process
set -euo pipefail
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
expert=docs/results/her_expert_FetchPush_2026-12-25/expert_warm305k.pt
data=datasets/FetchPush-hermix-1M
budget="updates=40000 eval.every=2000 eval.episodes=20 eval.final_episodes=100 checkpoint.every=2000 lr_schedule=cosine"
case "${STAGE:-train}" in
  dataset)
    [ -e $data ] || python -u recipes/collect.py --task FetchPush --transitions 1000000 \
      --mixture expert=0.1 random=0.9 --policy $expert --out $data --workers ${WORKERS:-2} ;;
  train)
    python -u recipes/sweep.py --root runs/hermix --summaries docs/results/hermix_runs \
      --algorithms ${ALGORITHMS:-am ddpg gofar_paper wgcsl gcsl} --tasks FetchPush \
      --dataset FetchPush=$data --seeds ${SEEDS:-0} --jobs ${JOBS:-2} --threads 1 --stack 1 \
      -- $budget precision=bf16 compile=true ;;
  *) echo "unknown STAGE ${STAGE}" >&2; exit 2 ;;
esac
