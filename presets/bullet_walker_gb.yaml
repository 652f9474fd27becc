# PyBullet Walker2D + GB: gray Kinetics-400-style natural videos behind the robot (the DBC / TIA
# setting of paper Sec. 5.1, on PyBullet). Bring your own videos:
#   --set simulator.distractor.path=/data/kinetics/driving_car
extends: bullet_base
description: PyBullet Walker2D with gray natural-video background (GB; needs csdream-pybullet)
simulator:
  task: walker
  distractor:
    name: kinetics
    path: null
    grayscale: true
    compositor: segmentation
    playback: continuous
    total_frames: 1000
