# Finger Spin on the standard, clean DMC suite (paper Appendix E.3).
extends: dmc_base
description: Finger Spin without distractors (clean DMC)
simulator:
  task: finger-spin
  distractor:
    name: none
world_model:
  lambda_mi: 1.0
