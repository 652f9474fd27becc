# Walker Run + GB, the paper's generalisation study (Appendix E.4, Figure 13): every video of the
# Kinetics-400 'driving car' class, sorted by name and split 80:20 into training and held-out
# evaluation videos (641 videos: 512 train, 129 eval). Evaluate on the held-out ones with
#   csdream eval RUN --distractor-split eval
extends: walker_run_gb
description: Walker Run with gray natural-video background, all videos split 80:20 train/eval (E.4)
simulator:
  distractor:
    select: null
    max_videos: null
    split_ratio: 0.8
