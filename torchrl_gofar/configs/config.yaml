# torchrl-gofar training recipe: python recipes/train.py [key=value ...]
# Every key is documented in docs/recipes.md; torchrl_gofar.training.resolve_config
# validates the whole config before any data is touched.
defaults:
  - algorithm: gofar
  - task: FetchReach
  - _self_
  # Hydra's job log to the console only: recipes/train.py opens run_dir/train.log itself,
  # once it holds the run directory's lock (Hydra would write it before any lock)
  - override hydra/job_logging: stdout

seed: 0
# several seeds in one process (stacked networks, one run directory per seed:
# run_dir's "seed<seed>" suffix, or a literal {seed}, names each); null: one run
seeds: null
# gradient updates. The paper trains 400k updates (G.2), the public code 40k
# (100 epochs x 20 cycles x 20); 10k keeps the default run under 15 min on 2 CPUs.
updates: 10000
# G.2: minibatches of 512 (table 3 says 256; the public code uses 512)
batch_size: 512
device: cpu
# torch threads per process. 1: on a busy 2-core machine 2 threads ran 2.5x slower
# (docs/performance.md); run several processes (recipes/sweep.py) for parallelism.
# null: torch's default (all cores)
num_threads: 1
# a run stops (RunDiverged) when a loss, a parameter or an Adam moment is non-finite or
# beyond +-divergence_bound (losses watched at every update on the device, read at each
# log window, evaluation and checkpoint; null: non-finite only). docs/reliability.md
divergence_bound: 1.0e+6
precision: fp32            # fp32 | bf16 (autocast for the network calls; weights stay fp32)
compile: false             # torch.compile the whole update as one graph (docs/performance.md)
lr_schedule: constant      # constant | cosine | linear: every learning rate decays to 0 at `updates`

dataset:
  path: null               # an EpisodicDataset directory (recipes/collect.py); null: collect + cache
  composition: null        # random | mixture; null: the task's (G.3)
  transitions: 300000      # size of a self-collected dataset (the paper's are 1M, G.3)
  seed: 0                  # collection seed of a self-collected dataset
  cache_dir: null          # null: $TORCHRL_GOFAR_CACHE or ~/.cache/torchrl_gofar/datasets
  workers: null            # collection processes; null: all cores
  verify: true             # check the dataset's sha256 when loading

eval:
  every: 2500              # updates between evaluations
  episodes: 20             # per evaluation (the public code uses 10)
  final_episodes: 100      # for the final metrics in final.json
  num_envs: 2
  seed: 1000               # the same evaluation episodes for every run

checkpoint:
  every: 2500

log:
  backend: csv             # csv | tensorboard | wandb | none (TorchRL loggers)
  every: 100
  project: torchrl-gofar   # wandb project

run_dir: runs/${task.name}/${algorithm.name}/seed${seed}
resume: false              # true: continue run_dir from its last checkpoint
progress: true
# the run's name in recipes/report.py's tables and plots (verbatim); null: the
# algorithm's, with the settings that set it apart where two runs of it would clash
label: null

# Hydra writes nothing into run_dir: recipes/train.py takes the run directory's lock
# first, then writes Hydra's .hydra/ copy of the config and train.log there itself
hydra:
  output_subdir: null
  run:
    dir: .
  sweep:
    dir: runs/multirun
    subdir: ${task.name}/${algorithm.name}/seed${seed}
  job:
    chdir: false
