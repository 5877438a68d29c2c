algorithm:
  hidden:
  - 256
  - 256
  - 256
  init: xavier
  gamma: 0.98
  lr_actor: 0.001
  lr_critic: 0.001
  relabel_ratio: 0.5
  goal_chaining: true
  chain_target: public
  num_random_actions: 10
  conservative_coeff: 1.0
  tau: 0.05
  target_update_every: 20
  name: am
task:
  name: FetchPush
  composition: mixture
seed: 2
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
run_dir: runs/hermix/FetchPush/am/seed2
resume: true
progress: false
label: null
