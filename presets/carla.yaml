# CARLA Town04 highway (DBC / Iso-Dream setting, paper Appendix C): settings only.
# csdream ships no CARLA simulator; a CARLA plugin registering the simulator 'carla' uses these values.
description: CARLA highway driving (needs a CARLA simulator plugin)
seed: 0
device: auto
simulator:
  name: carla
  image_size: 64
  action_repeat: 4          # Table 1: 4 for CARLA
  episode_length: 1000
  distractor:
    name: none
world_model:
  name: csrssm
  variant: csdreamer
  lambda_mi: 0.2            # Table 1: 0.2 for CARLA
  s_stoch: 32
  s_classes: 32
  s_deter: 512
  s_hidden: 512
  c_stoch: 16               # Table 1: 16 x 16 for CARLA
  c_classes: 16
  c_deter: 256              # Table 1: GRU 256 for CARLA
  c_hidden: 512
  mlp_layers: 2
train:
  steps: 1000000
  train_ratio: 512
