# The csdream side of the reference comparison (docs/learning.md): every setting is the one NM512 runs
# with in scripts/reference_comparison.sh. Not a paper setting.
description: "reference comparison with NM512/dreamerv3-torch: DreamerV3 (rssm) at small sizes on DMC finger_spin 32x32 (scripts/reference_comparison.sh)"
seed: 0
device: auto
simulator:
  name: dmc
  task: finger-spin
  image_size: 32
  action_repeat: 2
  episode_length: 1000
  render_quality: faithful
  distractor:
    name: none
world_model:
  name: rssm
  variant: dreamer
  stoch: 16
  classes: 16
  deter: 128
  hidden: 128
  cnn_depth: 16
  mlp_units: 128
agent:
  mlp_units: 128
  horizon: 15
train:
  steps: 100000
  batch_size: 16
  batch_length: 32
  train_ratio: 128
  prefill: 5000
  eval_every: 10000
  eval_episodes: 5
  eval_policy: mode
  checkpoint_every: 5000
  log_every: 1000
  threads: 1
