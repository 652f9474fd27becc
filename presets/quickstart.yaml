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
agent:
  mlp_units: 128
train:
  steps: 12000
  batch_size: 8
  batch_length: 32
  train_ratio: 64
  prefill: 2000
  replay_capacity: 100000
  eval_every: 6000
  eval_episodes: 2
  checkpoint_every: 2000
  log_every: 1000
