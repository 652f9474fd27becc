# The CPU-scale denoising benchmark: reach2d behind the synthetic distractor at full strength (its
# default 6 moving shapes; the quickstart uses 3). See cpu_reach2d_clean for the command.
extends: cpu_reach2d_clean
description: CPU-scale denoising benchmark, reach2d behind the synthetic distractor (6 shapes), 10K steps
simulator:
  distractor:
    name: synthetic
    num_shapes: 6
