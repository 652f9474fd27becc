#!/usr/bin/env bash
# Time a train step before (a git revision) and after (this working tree) a change, alternating the
# two sides in one sitting on one machine, as every speed claim here must be measured.
#
#   bash scripts/bench_before_after.sh REV [OUT (default $TMPDIR/bench_before_after)] [-- extra bench options]
#
# REV is checked out into a temporary git worktree and run with PYTHONPATH pointing at its src/;
# the working tree runs as installed. Per round, for each world model: REV, then the working tree.
# Environment: PRESET (walker_run_clean), WORLD_MODELS ("csrssm rssm"), ROUNDS (2). Default bench
# options: --precision fp32 --iters 3 --warmup 1 --env-steps 0 --replay-steps 0 (those after --
# replace them). Writes OUT/bench.jsonl (one line per run: side, round, world model, bench's JSON)
# and prints each run's median step, efficiency and peak RSS, then the medians per side.
# Don't run it beside a training run: the two sides must see the same machine.
set -euo pipefail
cd "$(dirname "$0")/.."
rev=${1:?usage: bash scripts/bench_before_after.sh REV [OUT] [-- bench options]}
shift
out=${TMPDIR:-/tmp}/bench_before_after
if [ $# -gt 0 ] && [ "$1" != "--" ]; then out=$1; shift; fi
if [ "${1:-}" = "--" ]; then shift; fi
bench_args=("$@")
if [ ${#bench_args[@]} -eq 0 ]; then
  bench_args=(--precision fp32 --iters 3 --warmup 1 --env-steps 0 --replay-steps 0)
fi
preset=${PRESET:-walker_run_clean}
world_models=${WORLD_MODELS:-csrssm rssm}
rounds=${ROUNDS:-2}

git rev-parse --verify --quiet "$rev^{commit}" >/dev/null || { echo "not a revision: $rev" >&2; exit 2; }
worktree=$(mktemp -d)
trap 'git worktree remove --force "$worktree" >/dev/null 2>&1 || rm -rf "$worktree"' EXIT
git worktree add --detach --quiet "$worktree" "$rev"
mkdir -p "$out"
: >"$out/bench.jsonl"
here=$(pwd)
python3 -m csdream_cli.hardware | tee "$out/hardware.txt"
for round in $(seq 1 "$rounds"); do
  for wm in $world_models; do
    for side in before after; do
      src=$here/src
      [ "$side" = before ] && src=$worktree/src
      log="$out/$side-$wm-$round.log"
      echo "round $round: $wm, $side ($([ "$side" = before ] && echo "$rev" || echo 'working tree'))" >&2
      PYTHONPATH=$src python3 -m csdream_cli bench --preset "$preset" --world-model "$wm" --json \
        "${bench_args[@]}" >"$log" 2>&1 || { echo "bench failed, see $log" >&2; exit 1; }
      printf '{"side": "%s", "round": %s, "world_model": "%s", "result": %s}\n' \
        "$side" "$round" "$wm" "$(tail -n 1 "$log")" >>"$out/bench.jsonl"
    done
  done
done
python3 - "$out/bench.jsonl" "$rev" <<'EOF'
import json, statistics, sys

rows = [json.loads(line) for line in open(sys.argv[1])]
print(f"{'side':<7} {'round':>5} {'world model':<12} {'step s':>8} {'efficiency':>10} {'peak RSS GiB':>12}")
for r in rows:
    b = r["result"]
    print(f"{r['side']:<7} {r['round']:>5} {r['world_model']:<12} {b['train_step']['median_s']:>8.2f} "
          f"{b['efficiency']:>10.2f} {b['peak_rss_gib']:>12.2f}")
print(f"medians over rounds (before = {sys.argv[2]}, after = the working tree):")
for wm in dict.fromkeys(r["world_model"] for r in rows):
    for side in ("before", "after"):
        mine = [r["result"] for r in rows if r["world_model"] == wm and r["side"] == side]
        step = statistics.median(b["train_step"]["median_s"] for b in mine)
        eff = statistics.median(b["efficiency"] for b in mine)
        rss = statistics.median(b["peak_rss_gib"] for b in mine)
        print(f"  {wm:<12} {side:<7} step {step:.2f} s, efficiency {eff:.2f}, peak RSS {rss:.2f} GiB")
EOF
