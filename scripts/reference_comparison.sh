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
#
# TASK=reach2d runs the quickstart's settings instead (docs/learning.md, section 3): csdream's
# reach2d with the quickstart's distractor at 16x16, plain Dreamer (rssm) at the quickstart's tiny
# sizes (8 x 8 latents, deter/hidden/MLP 64, CNN depth 16), world-model lr 1e-3, actor and critic
# lr 1e-4, discount 0.9, batch 16 x 16, train ratio 128, prefill 500, evaluations of 10 episodes
# every 1,000 env steps with the policy mode, 5,000 env steps by default. NM512 reaches the task
# through scripts/reference/csdream_reach2d.py, copied into its checkout, which needs csdream
# importable from NM512's venv: `pip install --no-deps -e .` plus pydantic gymnasium pyyaml rich typer.
set -euo pipefail
OUT=${1:?usage: bash scripts/reference_comparison.sh OUT [NM512_CHECKOUT NM512_PYTHON]}
NM512=${2:-}
NM512_PY=${3:-python3}
SEEDS=${SEEDS:-0}
TASK=${TASK:-finger_spin}
cd "$(dirname "$0")/.."
mkdir -p "$OUT"
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1 MKL_NUM_THREADS=1

if [ "$TASK" = "reach2d" ]; then
  STEPS=${STEPS:-5000}
  for seed in $SEEDS; do
    setsid nohup csdream train --preset quickstart --seed "$seed" --steps "$STEPS" \
      --set 'world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 1.0e-3}' \
      --set train.eval_policy=mode \
      --run-dir "$OUT/csdream-quickstart-rssm-seed$seed" --no-progress >> "$OUT/csdream-quickstart-rssm-seed$seed.log" 2>&1 &
    echo "csdream rssm seed $seed: $OUT/csdream-quickstart-rssm-seed$seed"
  done
  if [ -n "$NM512" ]; then
    cp scripts/reference/csdream_reach2d.py "$NM512/envs/csdream_reach2d.py"
    if ! grep -q 'suite == "csdream"' "$NM512/dreamer.py"; then  # one more suite in its make_env
      "$NM512_PY" - "$NM512/dreamer.py" <<'EOF'
import sys
path = sys.argv[1]
text = open(path).read()
anchor = '    elif suite == "minecraft":\n'
branch = ('    elif suite == "csdream":\n        import envs.csdream_reach2d as csdream_reach2d\n\n'
          '        env = csdream_reach2d.CsdreamReach2D(task, seed=config.seed + id)\n')
assert anchor in text, "NM512's make_env changed; add the csdream suite by hand"
open(path, "w").write(text.replace(anchor, branch + anchor, 1))
EOF
    fi
    if ! grep -q '^csdream_quickstart:' "$NM512/configs.yaml"; then
      cat >> "$NM512/configs.yaml" <<'EOF'

csdream_quickstart:
  steps: 5e3
  envs: 1
  parallel: False
  device: 'cpu'
  compile: False
  video_pred_log: False
  size: [16, 16]
  action_repeat: 1
  time_limit: 100
  prefill: 500
  pretrain: 1
  train_ratio: 128
  batch_size: 16
  batch_length: 16
  eval_every: 1e3
  eval_episode_num: 10
  log_every: 500
  model_lr: 1e-3
  discount: 0.9
  dyn_hidden: 64
  dyn_deter: 64
  dyn_stoch: 8
  dyn_discrete: 8
  units: 64
  encoder: {mlp_keys: '$^', cnn_keys: 'image', act: 'SiLU', norm: True, cnn_depth: 16, kernel_size: 4, minres: 4, mlp_layers: 5, mlp_units: 1024, symlog_inputs: True}
  decoder: {mlp_keys: '$^', cnn_keys: 'image', act: 'SiLU', norm: True, cnn_depth: 16, kernel_size: 4, minres: 4, mlp_layers: 5, mlp_units: 1024, cnn_sigmoid: False, image_dist: mse, vector_dist: symlog_mse, outscale: 1.0}
  actor: {layers: 2, dist: 'normal', entropy: 3e-4, unimix_ratio: 0.01, std: 'learned', min_std: 0.1, max_std: 1.0, temp: 0.1, lr: 1e-4, eps: 1e-5, grad_clip: 100.0, outscale: 1.0}
  critic: {layers: 2, dist: 'symlog_disc', slow_target: True, slow_target_update: 1, slow_target_fraction: 0.02, lr: 1e-4, eps: 1e-5, grad_clip: 100.0, outscale: 0.0}
EOF
    fi
    for seed in $SEEDS; do
      (cd "$NM512" && setsid nohup "$NM512_PY" dreamer.py --configs dmc_vision csdream_quickstart \
        --task csdream_quickstart --seed "$seed" --steps "$STEPS" --logdir "$OUT/nm512-quickstart-seed$seed" \
        >> "$OUT/nm512-quickstart-seed$seed.log" 2>&1 &)
      echo "NM512 seed $seed: $OUT/nm512-quickstart-seed$seed"
    done
  fi
  echo "re-run this command to resume; plot with: python scripts/plot_learning.py docs/images/reference_quickstart.png 'csdream rssm=$OUT/csdream-quickstart-rssm-seed*' 'NM512=$OUT/nm512-quickstart-seed*'"
  exit 0
fi
STEPS=${STEPS:-100000}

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
