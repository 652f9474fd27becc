# The README's first command: CsDreamer learns the embedded reach2d task (a point agent steered to a
# visible target in the arena's centre) behind the embedded synthetic video distractor, in minutes on 2 CPU cores,
# offline. Not a paper setting (for those: walker_run_gb and friends). Why these choices
# (docs/learning.md, section 3):
#  - reach2d, not a DMC task: no DMC task is learned from pixels in minutes on 2 cores;
#  - the target in the centre (simulator.target: center): with a random target per episode the reward
#    depends on two positions and ~2,000 updates were not enough on 2 of 3 seeds; with the centre
#    target every one of 5 seeds was at 69-83 after 4K env steps against a random policy's 49-55
#    (docs/learning.md, section 3);
#  - 4,000 env steps (1,750 updates): ~13 minutes on a fresh 2-core machine; 5K gains a few points
#    (81-87) for 3 more minutes;
#  - 16x16 frames and a large agent disc (simulator default): with a small disc the world model
#    reconstructs the background and never represents the agent;
#  - 3 moving shapes over the synthetic texture (its default is 6);
#  - discount 0.9: the task is myopic (the best action is always "towards the target") and its
#    episodes are 100 steps, so a 10-step horizon is enough and the critic has little to learn;
#  - world-model lr 1e-3 (DreamerV3: 1e-4) for tiny networks and few updates.
description: few-minute CPU demo that learns (reach2d + synthetic distractor, tiny networks)
seed: 0
device: auto
simulator:
  name: reach2d
  image_size: 16
  episode_length: 100
  target: center
  distractor:
    name: synthetic
    num_shapes: 3
world_model:
  name: csrssm
  variant: csdreamer
  lambda_mi: 1.0
  s_stoch: 8
  s_classes: 8
  s_deter: 64
  s_hidden: 64
  c_stoch: 8
  c_classes: 8
  c_deter: 64
  c_hidden: 64
  cnn_depth: 16
  mlp_units: 64
  lr: 1.0e-3
agent:
  discount: 0.9
  mlp_units: 64
  actor_lr: 1.0e-4
  critic_lr: 1.0e-4
  compile: steps            # small networks: ~1.7x faster updates; ~1-2 min of compiling the first time
train:
  steps: 4000
  batch_size: 16
  batch_length: 16
  train_ratio: 128          # 0.5 updates per agent step
  prefill: 500
  replay_capacity: 100000
  eval_every: 1000
  eval_episodes: 10
  checkpoint_every: 1000
  log_every: 500
  threads: 1                # tiny networks: one thread beats two (no OpenMP barriers per small op)
