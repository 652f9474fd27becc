#!/usr/bin/env bash
# csdream's DreamerV3 (`rssm`) next to the public PyTorch port NM512/dreamerv3-torch at the SAME small
# settings (docs/learning.md, "Reference learning curve"). Both run in the background, one torch
# thread each, and resume when this script is run again with the same OUT folder.
#
#   bash scripts/reference_comparison.sh OUT [NM512_CHECKOUT NM512_PYTHON]
#
# OUT             where both runs live (outside the repository), e.g. ~/csdream-reference
# NM512_CHECKOUT  a checkout of github.com/NM512/dreamerv3-torch (not part of csdream; nothing of it
#                 is copied here). Omit both NM512 arguments to run only the csdream side.
# NM512_PYTHON    the python of its own venv: torch==2.13.0, dm_control, mujoco, gym==0.26.2,
#                 'ruamel.yaml<0.18', tensorboard, opencv-python-headless, einops
#
# Settings (identical on both sides; DreamerV3 v1 defaults for everything not listed):
#   DMC finger_spin, 32x32 RGB, action repeat 2, 1000-step episodes, clean background, 1 env
#   RSSM deter 128, hidden 128, 16 x 16 discrete latents; CNN depth 16; MLP units 128, 2 layers
#   batch 16 x 32, train ratio 128 (one update every 4 agent steps), prefill 5000 env steps
#   evaluation every 10,000 env steps, 5 episodes, policy mode (what NM512 evaluates with)
#   seeds given by SEEDS (default "0"), STEPS env steps (default 100000)
set -euo pipefail
OUT=${1:?usage: bash scripts/reference_comparison.sh OUT [NM512_CHECKOUT NM512_PYTHON]}
NM512=${2:-}
NM512_PY=${3:-python3}
SEEDS=${SEEDS:-0}
STEPS=${STEPS:-100000}
cd "$(dirname "$0")/.."
mkdir -p "$OUT"
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1 MKL_NUM_THREADS=1

for seed in $SEEDS; do
  setsid nohup csdream train --preset reference_finger_spin_small --seed "$seed" --steps "$STEPS" \
    --run-dir "$OUT/csdream-rssm-seed$seed" --no-progress >> "$OUT/csdream-rssm-seed$seed.log" 2>&1 &
  echo "csdream rssm seed $seed: $OUT/csdream-rssm-seed$seed (log $OUT/csdream-rssm-seed$seed.log)"
done

if [ -n "$NM512" ]; then
  # The same settings as a config block of NM512's configs.yaml, appended once to that checkout.
  if ! grep -q '^csdream_small:' "$NM512/configs.yaml"; then
    cat >> "$NM512/configs.yaml" <<'EOF'

csdream_small:
  steps: 1e5
  envs: 1
  parallel: False
  device: 'cpu'
  compile: False
  video_pred_log: False
  size: [32, 32]
  action_repeat: 2
  time_limit: 1000
  prefill: 2500
  pretrain: 1
  train_ratio: 128
  batch_size: 16
  batch_length: 32
  eval_every: 1e4
  eval_episode_num: 5
  log_every: 1e3
  dyn_hidden: 128
  dyn_deter: 128
  dyn_stoch: 16
  dyn_discrete: 16
  units: 128
  encoder: {mlp_keys: '$^', cnn_keys: 'image', act: 'SiLU', norm: True, cnn_depth: 16, kernel_size: 4, minres: 4, mlp_layers: 5, mlp_units: 1024, symlog_inputs: True}
  decoder: {mlp_keys: '$^', cnn_keys: 'image', act: 'SiLU', norm: True, cnn_depth: 16, kernel_size: 4, minres: 4, mlp_layers: 5, mlp_units: 1024, cnn_sigmoid: False, image_dist: mse, vector_dist: symlog_mse, outscale: 1.0}
EOF
  fi
  for seed in $SEEDS; do
    (cd "$NM512" && setsid nohup "$NM512_PY" dreamer.py --configs dmc_vision csdream_small \
      --task dmc_finger_spin --seed "$seed" --steps "$STEPS" --logdir "$OUT/nm512-seed$seed" \
      >> "$OUT/nm512-seed$seed.log" 2>&1 &)
    echo "NM512 seed $seed: $OUT/nm512-seed$seed (log $OUT/nm512-seed$seed.log)"
  done
fi
echo "re-run this command to resume; plot with: python scripts/plot_learning.py docs/images/reference_curve.png 'csdream rssm=$OUT/csdream-rssm-seed*' 'NM512=$OUT/nm512-seed*'"
