#!/usr/bin/env bash
# Install csdream (Debian packages included) and run the whole test suite.
# pytest's exit code 5 ("no tests collected") fails this script like any other failure.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --with-plugins
export MUJOCO_GL=${MUJOCO_GL:-egl}
# csdream's suite, then each plugin package's own tests (installed above).
exec python3 -m pytest -q tests plugins/csdream-pybullet/tests plugins/csdream-atari/tests "$@"
