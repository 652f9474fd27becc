# The CPU-scale denoising benchmark behind natural videos (gray Kinetics 'driving car', as the
# paper's GB): --set simulator.distractor.path=/data/kinetics/driving_car
extends: cpu_reach2d_clean
description: CPU-scale benchmark, reach2d behind gray Kinetics videos (bring your own), 10K steps
simulator:
  distractor:
    name: kinetics
    path: null
    grayscale: true
    playback: continuous
    total_frames: 1000
