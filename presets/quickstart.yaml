# A meaningful CsDreamer run in a few minutes on 2 CPU cores, offline: Cartpole Balance with the
# embedded synthetic video distractor, 32x32 frames, tiny networks and a low train ratio.
# Not a paper setting: for the paper's, use walker_run_gb and friends.
extends: dmc_base
description: few-minute CPU demo (cartpole-balance + synthetic distractor, tiny networks)
simulator:
  task: cartpole-balance
  image_size: 32
  render_quality: fast
  distractor:
    name: synthetic
    compositor: segmentation
world_model:
  s_stoch: 8
  s_classes: 8
  s_deter: 128
  s_hidden: 128
  c_stoch: 8
  c_classes: 8
  c_deter: 64
  c_hidden: 64
  cnn_depth: 8
  mlp_units: 128
  lr: 3.0e-4                # higher than DreamerV3's 1e-4: tiny networks, few updates
agent:
  mlp_units: 128
  actor_lr: 1.0e-4
  critic_lr: 1.0e-4
train:
  steps: 6000
  batch_size: 16
  batch_length: 16
  train_ratio: 64           # 0.25 updates per agent step
  prefill: 1000
  replay_capacity: 100000
  eval_every: 3000
  eval_episodes: 2
  checkpoint_every: 1000
  log_every: 500
  threads: 1                # tiny networks: one thread beats two (no OpenMP barriers per small op)
