#!/bin/bash
# issue 24: cstssm vs csrssm train step at atari100k_pong shapes, alternating, quiet machine
OUT=/work/tmp/bench24; mkdir -p $OUT; : > $OUT/bench.jsonl
cd /work
for round in 1 2; do
  for wm in csrssm cstssm; do
    python -m csdream_cli bench --preset atari100k_pong --world-model $wm --precision fp32 \
      --iters 1 --warmup 1 --env-steps 0 --replay-steps 0 --json > $OUT/$wm-$round.log 2>&1
    echo "{\"round\": $round, \"world_model\": \"$wm\", \"result\": $(tail -n 1 $OUT/$wm-$round.log)}" >> $OUT/bench.jsonl
  done
done
