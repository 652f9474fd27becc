# Cheetah Run on the standard, clean DMC suite (paper Appendix E.3).
extends: dmc_base
description: Cheetah Run without distractors (clean DMC)
simulator:
  task: cheetah-run
  distractor:
    name: none
world_model:
  lambda_mi: 1.0
