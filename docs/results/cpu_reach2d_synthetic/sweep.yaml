format: 1
written: '2026-12-21T19:08:20+00:00'
launch:
  launcher: local
  jobs: 2
  max_retries: 2
preset: cpu_reach2d_synthetic
variants:
- csdreamer
- no_mi
- no_cd
- dreamer
lambdas:
- 1.0
lambdas_from: preset
seeds:
- 0
- 1
- 2
steps: 10000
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
  - train.steps=10000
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
  - '10000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/csdreamer-lambda1-seed0
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=csdreamer --set world_model.lambda_mi=1.0 --steps 10000 --seed 0 --run-dir /work/sweeps/cpu_reach2d_synthetic/csdreamer-lambda1-seed0 --no-progress
- name: csdreamer-lambda1-seed1
  variant: csdreamer
  lambda_mi: 1.0
  seed: 1
  dir: csdreamer-lambda1-seed1
  config: configs/csdreamer-lambda1-seed1.yaml
  log: csdreamer-lambda1-seed1/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=csdreamer
  - world_model.lambda_mi=1.0
  - seed=1
  - train.steps=10000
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
  - '10000'
  - --seed
  - '1'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/csdreamer-lambda1-seed1
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=csdreamer --set world_model.lambda_mi=1.0 --steps 10000 --seed 1 --run-dir /work/sweeps/cpu_reach2d_synthetic/csdreamer-lambda1-seed1 --no-progress
- name: csdreamer-lambda1-seed2
  variant: csdreamer
  lambda_mi: 1.0
  seed: 2
  dir: csdreamer-lambda1-seed2
  config: configs/csdreamer-lambda1-seed2.yaml
  log: csdreamer-lambda1-seed2/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=csdreamer
  - world_model.lambda_mi=1.0
  - seed=2
  - train.steps=10000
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
  - '10000'
  - --seed
  - '2'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/csdreamer-lambda1-seed2
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=csdreamer --set world_model.lambda_mi=1.0 --steps 10000 --seed 2 --run-dir /work/sweeps/cpu_reach2d_synthetic/csdreamer-lambda1-seed2 --no-progress
- name: no_mi-seed0
  variant: no_mi
  lambda_mi: 0.0
  seed: 0
  dir: no_mi-seed0
  config: configs/no_mi-seed0.yaml
  log: no_mi-seed0/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=no_mi
  - world_model.lambda_mi=0.0
  - seed=0
  - train.steps=10000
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
  - world_model.variant=no_mi
  - --set
  - world_model.lambda_mi=0.0
  - --steps
  - '10000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/no_mi-seed0
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=no_mi --set world_model.lambda_mi=0.0 --steps 10000 --seed 0 --run-dir /work/sweeps/cpu_reach2d_synthetic/no_mi-seed0 --no-progress
- name: no_mi-seed1
  variant: no_mi
  lambda_mi: 0.0
  seed: 1
  dir: no_mi-seed1
  config: configs/no_mi-seed1.yaml
  log: no_mi-seed1/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=no_mi
  - world_model.lambda_mi=0.0
  - seed=1
  - train.steps=10000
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
  - world_model.variant=no_mi
  - --set
  - world_model.lambda_mi=0.0
  - --steps
  - '10000'
  - --seed
  - '1'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/no_mi-seed1
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=no_mi --set world_model.lambda_mi=0.0 --steps 10000 --seed 1 --run-dir /work/sweeps/cpu_reach2d_synthetic/no_mi-seed1 --no-progress
- name: no_mi-seed2
  variant: no_mi
  lambda_mi: 0.0
  seed: 2
  dir: no_mi-seed2
  config: configs/no_mi-seed2.yaml
  log: no_mi-seed2/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=no_mi
  - world_model.lambda_mi=0.0
  - seed=2
  - train.steps=10000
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
  - world_model.variant=no_mi
  - --set
  - world_model.lambda_mi=0.0
  - --steps
  - '10000'
  - --seed
  - '2'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/no_mi-seed2
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=no_mi --set world_model.lambda_mi=0.0 --steps 10000 --seed 2 --run-dir /work/sweeps/cpu_reach2d_synthetic/no_mi-seed2 --no-progress
- name: no_cd-seed0
  variant: no_cd
  lambda_mi: 0.0
  seed: 0
  dir: no_cd-seed0
  config: configs/no_cd-seed0.yaml
  log: no_cd-seed0/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=no_cd
  - world_model.lambda_mi=0.0
  - seed=0
  - train.steps=10000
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
  - world_model.variant=no_cd
  - --set
  - world_model.lambda_mi=0.0
  - --steps
  - '10000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/no_cd-seed0
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=no_cd --set world_model.lambda_mi=0.0 --steps 10000 --seed 0 --run-dir /work/sweeps/cpu_reach2d_synthetic/no_cd-seed0 --no-progress
- name: no_cd-seed1
  variant: no_cd
  lambda_mi: 0.0
  seed: 1
  dir: no_cd-seed1
  config: configs/no_cd-seed1.yaml
  log: no_cd-seed1/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=no_cd
  - world_model.lambda_mi=0.0
  - seed=1
  - train.steps=10000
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
  - world_model.variant=no_cd
  - --set
  - world_model.lambda_mi=0.0
  - --steps
  - '10000'
  - --seed
  - '1'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/no_cd-seed1
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=no_cd --set world_model.lambda_mi=0.0 --steps 10000 --seed 1 --run-dir /work/sweeps/cpu_reach2d_synthetic/no_cd-seed1 --no-progress
- name: no_cd-seed2
  variant: no_cd
  lambda_mi: 0.0
  seed: 2
  dir: no_cd-seed2
  config: configs/no_cd-seed2.yaml
  log: no_cd-seed2/train.log
  overrides:
  - world_model.name=csrssm
  - world_model.variant=no_cd
  - world_model.lambda_mi=0.0
  - seed=2
  - train.steps=10000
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
  - world_model.variant=no_cd
  - --set
  - world_model.lambda_mi=0.0
  - --steps
  - '10000'
  - --seed
  - '2'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/no_cd-seed2
  - --no-progress
  command_line: /root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set world_model.name=csrssm --set world_model.variant=no_cd --set world_model.lambda_mi=0.0 --steps 10000 --seed 2 --run-dir /work/sweeps/cpu_reach2d_synthetic/no_cd-seed2 --no-progress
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
  - train.steps=10000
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
  - '10000'
  - --seed
  - '0'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/dreamer-seed0
  - --no-progress
  command_line: '/root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set ''world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'' --steps 10000 --seed 0 --run-dir /work/sweeps/cpu_reach2d_synthetic/dreamer-seed0 --no-progress'
- name: dreamer-seed1
  variant: dreamer
  lambda_mi: null
  seed: 1
  dir: dreamer-seed1
  config: configs/dreamer-seed1.yaml
  log: dreamer-seed1/train.log
  overrides:
  - 'world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - seed=1
  - train.steps=10000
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
  - '10000'
  - --seed
  - '1'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/dreamer-seed1
  - --no-progress
  command_line: '/root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set ''world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'' --steps 10000 --seed 1 --run-dir /work/sweeps/cpu_reach2d_synthetic/dreamer-seed1 --no-progress'
- name: dreamer-seed2
  variant: dreamer
  lambda_mi: null
  seed: 2
  dir: dreamer-seed2
  config: configs/dreamer-seed2.yaml
  log: dreamer-seed2/train.log
  overrides:
  - 'world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'
  - seed=2
  - train.steps=10000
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
  - '10000'
  - --seed
  - '2'
  - --run-dir
  - /work/sweeps/cpu_reach2d_synthetic/dreamer-seed2
  - --no-progress
  command_line: '/root/.pyenv/versions/3.11.7/bin/python -m csdream_cli train --preset cpu_reach2d_synthetic --set ''world_model={name: rssm, variant: dreamer, stoch: 8, classes: 8, deter: 64, hidden: 64, cnn_depth: 16, mlp_units: 64, lr: 0.001}'' --steps 10000 --seed 2 --run-dir /work/sweeps/cpu_reach2d_synthetic/dreamer-seed2 --no-progress'
