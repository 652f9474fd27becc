# PyBullet locomotion from 64x64 pixels with CsDreamer at DreamerV3 size S (the DMC settings of
# paper Table 1). Every bullet_* preset extends this file; it needs the csdream-pybullet plugin:
#   pip install ./plugins/csdream-pybullet
description: PyBullet base settings (CsDreamer size S, DMC settings of Table 1; needs the csdream-pybullet plugin)
seed: 0
device: auto
simulator:
  name: bullet
  task: hopper
  image_size: 64
  action_repeat: 2          # as DMC in Table 1
  episode_length: 1000      # env steps of 0.0165 s (500 agent steps)
  distractor:
    name: none
world_model:
  name: csrssm
  variant: csdreamer
  lambda_mi: 1.0            # Table 1's DMC value (the paper reports no PyBullet runs)
  s_stoch: 32               # s: 32 x 32 discrete latents
  s_classes: 32
  s_deter: 512
  s_hidden: 512
  c_stoch: 32               # c: 32 x 32 discrete latents, as DMC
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
  steps: 500000             # environment steps, as the paper's DMC plots
  train_ratio: 512          # DreamerV3 dmc_vision
  batch_size: 16
  batch_length: 64
