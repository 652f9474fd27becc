# Hopper Hop on the standard, clean DMC suite (paper Appendix E.3).
extends: dmc_base
description: Hopper Hop without distractors (clean DMC)
simulator:
  task: hopper-hop
  distractor:
    name: none
world_model:
  lambda_mi: 1.0
