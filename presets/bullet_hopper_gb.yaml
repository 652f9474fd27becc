# PyBullet Hopper + GB: gray Kinetics-400-style natural videos behind the robot (the DBC / TIA
# setting of paper Sec. 5.1, on PyBullet). Sky and ground are replaced exactly, from the tiny
# renderer's segmentation map. Bring your own videos:
#   --set simulator.distractor.path=/data/kinetics/driving_car
extends: bullet_base
description: PyBullet Hopper with gray natural-video background (GB; needs csdream-pybullet)
simulator:
  task: hopper
  distractor:
    name: kinetics
    path: null
    grayscale: true
    compositor: segmentation      # exact; color_threshold (DBC's mask) works too
    playback: continuous          # DBC: one 1000-frame buffer playing across episodes
    total_frames: 1000
