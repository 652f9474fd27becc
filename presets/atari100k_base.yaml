# Atari 100K (paper Appendix E.2): 100K agent steps = 400K frames at action repeat 4.
# The 26 games' presets (atari100k_<game>) extend this file; they need the csdream-atari plugin.
description: Atari 100K base settings (needs the csdream-atari plugin)
seed: 0
device: auto
simulator:
  name: atari
  image_size: 64
  action_repeat: 4          # Table 1: frameskip 4
  distractor:
    name: none
world_model:
  name: csrssm
  variant: csdreamer
  lambda_mi: 0.2            # Table 1: 0.2 for Atari
  s_stoch: 32
  s_classes: 32
  s_deter: 512
  s_hidden: 512
  c_stoch: 8                # Table 1: 8 x 8 for Atari
  c_classes: 8
  c_deter: 128              # Table 1: GRU 128 for Atari
  c_hidden: 512
  mlp_layers: 2
train:
  steps: 400000             # environment frames (100K agent steps)
  train_ratio: 1024         # DreamerV3 atari100k
