# Cheetah Run + GB: gray Kinetics-400 'driving car' videos as background (DBC / TIA setting, paper Sec. 5.1).
# Bring your own videos: --set simulator.distractor.path=/data/kinetics/driving_car
extends: dmc_base
description: Cheetah Run with gray natural-video background (GB)
simulator:
  task: cheetah-run
  distractor:
    name: kinetics
    path: null
    grayscale: true
    select: "A*"                  # the paper's main GB setting (Appendix E.4): the 16 'A' videos of TIA
    max_videos: 16
    compositor: color_threshold   # DBC's (B > G) & (B > R) mask, to match the GB numbers of DBC/TIA
    playback: continuous          # DBC: one 1000-frame buffer playing across episodes
    total_frames: 1000
world_model:
  lambda_mi: 1.0
