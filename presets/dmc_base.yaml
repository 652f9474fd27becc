# DeepMind Control from 64x64 pixels with CsDreamer at DreamerV3 size S (paper Table 1, Appendix D).
# Every DMC preset extends this file; it is not meant to be trained directly.
description: DMC base settings (CsDreamer size S, Table 1)
seed: 0
device: auto
simulator:
  name: dmc
  task: walker-run
  image_size: 64
  action_repeat: 2          # Table 1: 2 for DMC
  episode_length: 1000      # environment steps (500 agent steps)
  render_quality: faithful  # the stock suite; 'fast' turns off shadows/reflections/multisampling
  distractor:
    name: none
world_model:
  name: csrssm
  variant: csdreamer
  lambda_mi: 1.0            # Table 1: 1.0 for DMC (10 for Hopper Hop + GB)
  s_stoch: 32               # s: 32 x 32 discrete latents
  s_classes: 32
  s_deter: 512              # GRU recurrent units of s
  s_hidden: 512             # dense hidden units of s
  c_stoch: 32               # c: 32 x 32 discrete latents for DMC
  c_classes: 32
  c_deter: 512
  c_hidden: 512
  mlp_layers: 2
  beta_dyn_s: 0.5
  beta_rep_s: 0.1
  beta_dyn_c: 0.5
  beta_rep_c: 0.1
agent:
  horizon: 15
  mlp_layers: 2
train:
  steps: 500000             # environment steps, as the paper's plots
  train_ratio: 512          # DreamerV3 dmc_vision
  batch_size: 16
  batch_length: 64
