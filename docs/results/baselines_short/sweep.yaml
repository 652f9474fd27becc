format: 1
written: '2026-12-21T16:38:52+00:00'
launch:
  launcher: local
  jobs: 1
  max_retries: 1
preset: cpu_reach2d_synthetic
variants:
- csdreamer
- dreamer
- tia
- denoised_mdp
- iso_dream
lambdas:
- 1.0
lambdas_from: preset
seeds:
- 0
steps: 2000
overrides: []
runs:
- name: csdreamer-lambda1-seed0
  variant: csdreamer
  lambda_mi: 1.0
  seed: 0
  dir: csdreamer-lambda1-seed0
  config: configs/csdreamer-lambda1-seed0.yaml
  log: csdreamer-lambda1-seed0/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=csdreamer
  - world_model.lambda_mi=1.0
  - seed=0
  - train.steps=2000
  command:
  - /root/.pyenv/versions/3.11.7/bin/python
  - -m
  - csdream_cli
  - train
  - --preset
  - cpu_reach2d_synthetic
  - --set
  - world_model.name=csrssm
  - --set
  - world_model.variant=csdreamer
  - --set
  - world_model.lambda_mi=1.0
  - --steps
  - '2000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/baselines_short/csdreamer-lambda1-seed0
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=csdreamer --set world_model.lambda_mi=1.0 --steps 2000 --seed 0 --run-dir /work/sweeps/baselines_short/csdreamer-lambda1-seed0 --no-progress
- name: dreamer-seed0
  variant: dreamer
  lambda_mi: null
  seed: 0
  dir: dreamer-seed0
  config: configs/dreamer-seed0.yaml
  log: dreamer-seed0/train.log
  overrides:
  - 'world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - seed=0
  - train.steps=2000
  command:
  - /root/.pyenv/versions/3.11.7/bin/python
  - -m
  - csdream_cli
  - train
  - --preset
  - cpu_reach2d_synthetic
  - --set
  - 'world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - --steps
  - '2000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/baselines_short/dreamer-seed0
  - --no-progress
  command_line: '/root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set ''world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'' --steps 2000 --seed 0 --run-dir /work/sweeps/baselines_short/dreamer-seed0 --no-progress'
- name: tia-seed0
  variant: tia
  lambda_mi: null
  seed: 0
  dir: tia-seed0
  config: configs/tia-seed0.yaml
  log: tia-seed0/train.log
  overrides:
  - 'world_model={name: tia, variant: tia, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - seed=0
  - train.steps=2000
  command:
  - /root/.pyenv/versions/3.11.7/bin/python
  - -m
  - csdream_cli
  - train
  - --preset
  - cpu_reach2d_synthetic
  - --set
  - 'world_model={name: tia, variant: tia, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - --steps
  - '2000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/baselines_short/tia-seed0
  - --no-progress
  command_line: '/root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set ''world_model={name: tia, variant: tia, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'' --steps 2000 --seed 0 --run-dir /work/sweeps/baselines_short/tia-seed0 --no-progress'
- name: denoised_mdp-seed0
  variant: denoised_mdp
  lambda_mi: null
  seed: 0
  dir: denoised_mdp-seed0
  config: configs/denoised_mdp-seed0.yaml
  log: denoised_mdp-seed0/train.log
  overrides:
  - 'world_model={name: denoised_mdp, variant: denoised_mdp, x_stoch: 8, x_classes: 8, x_deter: 64, x_hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - seed=0
  - train.steps=2000
  command:
  - /root/.pyenv/versions/3.11.7/bin/python
  - -m
  - csdream_cli
  - train
  - --preset
  - cpu_reach2d_synthetic
  - --set
  - 'world_model={name: denoised_mdp, variant: denoised_mdp, x_stoch: 8, x_classes: 8, x_deter: 64, x_hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - --steps
  - '2000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/baselines_short/denoised_mdp-seed0
  - --no-progress
  command_line: '/root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set ''world_model={name: denoised_mdp, variant: denoised_mdp, x_stoch: 8, x_classes: 8, x_deter: 64, x_hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'' --steps 2000 --seed 0 --run-dir /work/sweeps/baselines_short/denoised_mdp-seed0 --no-progress'
- name: iso_dream-seed0
  variant: iso_dream
  lambda_mi: null
  seed: 0
  dir: iso_dream-seed0
  config: configs/iso_dream-seed0.yaml
  log: iso_dream-seed0/train.log
  overrides:
  - 'world_model={name: iso_dream, variant: iso_dream, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - seed=0
  - train.steps=2000
  command:
  - /root/.pyenv/versions/3.11.7/bin/python
  - -m
  - csdream_cli
  - train
  - --preset
  - cpu_reach2d_synthetic
  - --set
  - 'world_model={name: iso_dream, variant: iso_dream, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - --steps
  - '2000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/baselines_short/iso_dream-seed0
  - --no-progress
  command_line: '/root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set ''world_model={name: iso_dream, variant: iso_dream, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'' --steps 2000 --seed 0 --run-dir /work/sweeps/baselines_short/iso_dream-seed0 --no-progress'
