# PyBullet HalfCheetah + CB: colour DAVIS 2017 videos behind the robot (after the Distracting
# Control Suite, dynamic, all 90 videos). DCS's skybox method is MuJoCo-only, so the frame is
# composited through the segmentation map instead. Bring your own DAVIS copy:
#   --set simulator.distractor.path=/data/DAVIS/JPEGImages/480p
extends: bullet_base
description: PyBullet HalfCheetah with colourful DAVIS video background (CB; needs csdream-pybullet)
simulator:
  task: cheetah
  distractor:
    name: davis
    path: null
    videos: all
    dynamic: true
    grayscale: false
    compositor: segmentation
