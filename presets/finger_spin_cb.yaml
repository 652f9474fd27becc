# Finger Spin + CB: colour DAVIS 2017 videos in the skybox (Distracting Control Suite, dynamic, all 90 videos).
# Bring your own DAVIS copy: --set simulator.distractor.path=/data/DAVIS/JPEGImages/480p
extends: dmc_base
description: Finger Spin with colourful DAVIS video background (CB)
simulator:
  task: finger-spin
  distractor:
    name: davis
    path: null
    videos: all
    dynamic: true
    grayscale: false
    compositor: skybox
world_model:
  lambda_mi: 1.0
