algorithm:
  variant: gofar
  hidden:
  - 256
  - 256
  - 256
  gamma: 0.98
  lr_actor: 0.001
  lr_critic: 0.001
  lr_discriminator: 0.0005
  gradient_penalty: 0.01
  discriminator_hidden:
  - 256
  - 256
  - 256
  discriminator_activation: tanh
  discriminator_normalized: true
  discriminator_schedule: interleaved
  goal_statistics: desired
  init: xavier
  dual_scale: 2.0
  actor_action_reduction: mean
  divergence: null
  relabel_ratio: null
  max_weight: variant
  delay_value: true
  tau: 0.05
  target_update_every: 20
  name: gofar
task:
  name: FetchReach
  composition: random
seed: 0
seeds: null
updates: 10000
batch_size: 512
device: cpu
num_threads: 1
divergence_bound: 1000000.0
precision: fp32
compile: false
lr_schedule: constant
dataset:
  path: null
  composition: random
  transitions: 300000
  seed: 0
  cache_dir: null
  workers: null
  verify: true
eval:
  every: 2500
  episodes: 20
  final_episodes: 100
  num_envs: 2
  seed: 1000
checkpoint:
  every: 2500
log:
  backend: csv
  every: 100
  project: torchrl-gofar
run_dir: /tmp/readme_new
resume: false
progress: true
label: null
