#!/usr/bin/env bash
# README main job side by side: today's default step (core 0) vs 95e9283's fast path (core 1)
set -u
rm -rf /tmp/oldcache /tmp/readme_new /tmp/readme_old
cp -r ~/.cache/torchrl_gofar/datasets /tmp/oldcache
uptime > /tmp/bench/load_start.txt
cd /work/main && /usr/bin/time -v taskset -c 0 .venv/bin/python recipes/train.py run_dir=/tmp/readme_new > /tmp/bench/readme_new.txt 2>&1 &
cd /tmp/old && PYTHONPATH=/tmp/old TORCHRL_GOFAR_CACHE=/tmp/oldcache /usr/bin/time -v taskset -c 1 /work/main/.venv/bin/python recipes/train.py run_dir=/tmp/readme_old > /tmp/bench/readme_old.txt 2>&1 &
( while sleep 60; do uptime >> /tmp/bench/load.txt; done ) &
LP=$!
wait %1 %2
kill $LP
