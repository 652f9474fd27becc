# PyBullet Hopper with csdream's embedded synthetic videos as background: no files needed, works
# offline (runs are labelled synthetic: true, so no result passes for a natural-video one).
extends: bullet_base
description: PyBullet Hopper with synthetic moving-texture background (offline; needs csdream-pybullet)
simulator:
  task: hopper
  distractor:
    name: synthetic
    grayscale: false
    compositor: segmentation
