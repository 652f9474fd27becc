# The CPU-scale denoising benchmark (docs/learning.md, section 4) without a distractor: the
# quickstart's settings on reach2d (target in the centre) for 10K env steps, twice the quickstart's
# (about 25 minutes per run on one core of a 2-core machine, two runs at a time). The
# _synthetic and _video presets put a distractor behind the same task. The paper's comparison:
#   csdream ablate --preset cpu_reach2d_synthetic --variants csdreamer,no_mi,no_cd,dreamer \
#       --seeds 0,1,2 --jobs 2 --out sweeps/cpu_reach2d_synthetic
#   csdream ablate --report sweeps/cpu_reach2d_synthetic
description: CPU-scale benchmark, reach2d on a plain background, 10K steps
seed: 0
device: auto
simulator:
  name: reach2d
  image_size: 16
  episode_length: 100
  target: center
  distractor:
    name: none
world_model:
  name: csrssm
  variant: csdreamer
  lambda_mi: 1.0
  s_stoch: 8
  s_classes: 8
  s_deter: 64
  s_hidden: 64
  c_stoch: 8
  c_classes: 8
  c_deter: 64
  c_hidden: 64
  cnn_depth: 16
  mlp_units: 64
  lr: 1.0e-3
agent:
  discount: 0.9
  mlp_units: 64
  actor_lr: 1.0e-4
  critic_lr: 1.0e-4
  compile: steps            # small networks: ~1.7x faster updates; ~1-2 min of compiling the first time
train:
  steps: 10000
  batch_size: 16
  batch_length: 16
  train_ratio: 128          # 0.5 updates per agent step
  prefill: 500
  replay_capacity: 100000
  eval_every: 1000
  eval_episodes: 10
  checkpoint_every: 2000
  log_every: 1000
  threads: 1                # tiny networks: one thread beats two (no OpenMP barriers per small op)
