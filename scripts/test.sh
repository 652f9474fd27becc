#!/usr/bin/env bash
# Install csdream (Debian packages included) and run the whole test suite.
# pytest's exit code 5 ("no tests collected") fails this script like any other failure.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --with-plugins
export MUJOCO_GL=${MUJOCO_GL:-egl}
# which kind of host runs the suite (AVX2 only, or AVX-512 with native bf16), with any
# ONEDNN_MAX_CPU_ISA / ATEN_CPU_CAPABILITY limit, e.g.
# "cpu: AMD EPYC; avx2 yes; avx512f no; avx512_bf16 no; amx_bf16 no; torch capability AVX2; native bf16 no"
python3 -m csdream_cli.hardware
# csdream's suite, then each plugin package's own tests (installed above).
exec python3 -m pytest -q tests plugins/csdream-pybullet/tests plugins/csdream-atari/tests "$@"
