algorithm:
  hidden:
  - 256
  - 256
  - 256
  init: xavier
  gamma: 0.98
  lr_actor: 0.0005
  relabel_ratio: 1.0
  probabilistic: false
  name: gcsl
task:
  name: FetchPush
  composition: mixture
seed: 1
seeds: null
updates: 40000
batch_size: 512
device: cpu
num_threads: 1
divergence_bound: 1000000.0
precision: bf16
compile: true
lr_schedule: cosine
dataset:
  path: datasets/FetchPush-hermix-1M
  composition: mixture
  transitions: 300000
  seed: 0
  cache_dir: null
  workers: null
  verify: true
eval:
  every: 2000
  episodes: 20
  final_episodes: 100
  num_envs: 2
  seed: 1000
checkpoint:
  every: 2000
log:
  backend: csv
  every: 100
  project: torchrl-gofar
run_dir: runs/hermix/FetchPush/gcsl/seed1
resume: true
progress: false
label: null
