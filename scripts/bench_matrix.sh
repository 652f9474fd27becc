#!/usr/bin/env bash
# The README's Performance matrix in one command: `csdream bench` of the train step (update only:
# --env-steps 0 --replay-steps 0, so the simulator is not built; with --op-breakdown) for both world models in fp32 and
# bf16, plus on CUDA (csrssm first, the GPU target) the train step replayed as one CUDA graph,
# torch.compile and one-pass CNNs; one JSON line per run in OUT/bench.jsonl, each
# run's full output in OUT/<name>.log, and a summary table at the end.
#
#   bash scripts/bench_matrix.sh                        # this machine (CUDA when present)
#   DEVICE=cuda ITERS=10 WARMUP=3 OUT=bench-h100 bash scripts/bench_matrix.sh
#   PRECISIONS="fp32 bf16" bash scripts/bench_matrix.sh  # bf16 too on a CPU that emulates it
#   DRY_RUN=1 bash scripts/bench_matrix.sh              # print the runs, run none
#
# PRECISIONS defaults to fp32 plus bf16 where the hardware computes bf16 natively (a CUDA device
# with bf16, a CPU with AMX-BF16 or AVX512-BF16: python -m csdream_cli.hardware --bench-precisions):
# emulated bf16 takes many times longer than fp32 and says nothing about the hosts bf16 is for.
#
# It calls `python -m csdream_cli`, so it also runs where csdream is importable but not installed
# as a command (PYTHONPATH). A run that fails or passes RUN_TIMEOUT seconds is reported and skipped.
set -uo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
DEVICE=${DEVICE:-auto}
PRESET=${PRESET:-walker_run_clean}
OUT=${OUT:-bench-matrix}
RUN_TIMEOUT=${RUN_TIMEOUT:-900}
if [ "$DEVICE" = auto ]; then
  DEVICE=$("$PYTHON" -c "import torch; print('cuda' if torch.cuda.is_available() else 'cpu')")
fi
case "$DEVICE" in
  cuda*) ITERS=${ITERS:-10}; WARMUP=${WARMUP:-3} ;;
  *) ITERS=${ITERS:-3}; WARMUP=${WARMUP:-1} ;;
esac
if [ -z "${PRECISIONS:-}" ]; then
  PRECISIONS=$("$PYTHON" -m csdream_cli.hardware --bench-precisions "$DEVICE") || exit 1
fi
echo "precisions: $PRECISIONS" >&2
mkdir -p "$OUT"
: > "$OUT/bench.jsonl"

run() {  # name, then csdream bench arguments (with --precision P); skipped unless P is in PRECISIONS
  local name=$1; shift
  local args=" $* " precision
  precision=${args#* --precision }; precision=${precision%% *}
  case " $PRECISIONS " in *" $precision "*) ;; *) return 0 ;; esac
  echo "== $name: csdream bench $*" >&2
  if [ -n "${DRY_RUN:-}" ]; then return 0; fi
  if timeout "$RUN_TIMEOUT" "$PYTHON" -m csdream_cli bench --preset "$PRESET" --device "$DEVICE" \
      --iters "$ITERS" --warmup "$WARMUP" --env-steps 0 --replay-steps 0 --op-breakdown --json "$@" > "$OUT/$name.log" 2>&1; then
    grep '^{' "$OUT/$name.log" | tail -n 1 | "$PYTHON" -c "import json, sys; r = json.loads(sys.stdin.read()); r['run'] = '$name'; print(json.dumps(r))" >> "$OUT/bench.jsonl"
  else
    echo "   $name failed or timed out (exit $?); see $OUT/$name.log" >&2
    tail -n 3 "$OUT/$name.log" >&2
  fi
}

case "$DEVICE" in
  cuda*)  # the issue's GPU target first (csrssm steps/s), the slow compiling runs last
    run csrssm-bf16 --world-model csrssm --precision bf16
    run csrssm-bf16-cuda-graph --world-model csrssm --precision bf16 --cuda-graph
    run csrssm-fp32 --world-model csrssm --precision fp32
    run csrssm-fp32-cuda-graph --world-model csrssm --precision fp32 --cuda-graph
    run rssm-bf16-cuda-graph --world-model rssm --precision bf16 --cuda-graph
    run rssm-fp32 --world-model rssm --precision fp32
    run rssm-bf16 --world-model rssm --precision bf16
    run csrssm-bf16-one-pass-cnn --world-model csrssm --precision bf16 --set world_model.cnn_chunk_frames=0
    run csrssm-bf16-compile --world-model csrssm --precision bf16 --compile modules
    run csrssm-bf16-compile-cuda-graph --world-model csrssm --precision bf16 --compile modules --cuda-graph
    run rssm-bf16-compile --world-model rssm --precision bf16 --compile modules
    ;;
  *)
    run csrssm-fp32 --world-model csrssm --precision fp32
    run csrssm-bf16 --world-model csrssm --precision bf16
    run rssm-fp32 --world-model rssm --precision fp32
    run rssm-bf16 --world-model rssm --precision bf16
    ;;
esac

if [ -n "${DRY_RUN:-}" ]; then exit 0; fi
"$PYTHON" - "$OUT/bench.jsonl" <<'EOF'
import json, sys
rows = [json.loads(line) for line in open(sys.argv[1]) if line.strip()]
print(f"{'run':28s} {'device':8s} {'step s':>8s} {'steps/s':>8s} {'WM s':>7s} {'beh s':>7s} {'eff':>6s} "
      f"{'no-FLOP s':>9s} {'RSS GiB':>8s} {'GPU GiB':>8s}")
for r in rows:
    step = r["train_step"]["median_s"]
    gpu = r.get("peak_gpu_memory_gib")
    # time in ops without FLOPs in the op-by-op step (what caps the efficiency however fast matmuls run)
    no_flop = sum(p["categories"]["no-FLOP ops"]["seconds"] for p in r["op_breakdown"]["phases"].values())
    # a CUDA-graph replay times whole steps only
    wm, beh = (f"{r[k]['median_s']:7.3f}" if r[k] else f"{'-':>7s}" for k in ("world_model_update", "behavior_update"))
    print(f"{r['run']:28s} {r['device']:8s} {step:8.3f} {1 / step:8.2f} {wm} {beh} {r['efficiency']:6.1%} "
          f"{no_flop:9.3f} {r['peak_rss_gib']:8.2f} {'-' if gpu is None else f'{gpu:.2f}':>8s}")
print(f"({len(rows)} runs; JSON lines in {sys.argv[1]})")
EOF
