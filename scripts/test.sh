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
# The linter first (a second); the type checker alongside the tests (a minute or two from a cold
# cache), its verdict after them: either failing fails this script.
python3 -m ruff check --no-cache .
mypy_log=$(mktemp)
python3 -m mypy >"$mypy_log" 2>&1 &
mypy_pid=$!
# csdream's suite, then each plugin package's own tests (installed above), on two pytest-xdist
# workers (one per core of the 2-core machines; tests/conftest.py gives each one torch thread).
# --dist loadfile keeps a test file on one worker, so a module's shared fixtures (a trained run,
# the CLI commands of test_failure_classes.py) are built once. -p no:xdist runs it serially.
# --durations prints the slowest tests, so a CI log shows where the suite's minutes go.
status=0
python3 -m pytest -q -n 2 --dist loadfile --durations=30 tests plugins/csdream-pybullet/tests plugins/csdream-atari/tests plugins/csdream-carla/tests "$@" || status=$?
mypy_status=0
wait "$mypy_pid" || mypy_status=$?
echo "type check (mypy):"
cat "$mypy_log"
rm -f "$mypy_log"
if [ "$status" -eq 0 ] && [ "$mypy_status" -ne 0 ]; then
  status=$mypy_status
fi
exit "$status"
