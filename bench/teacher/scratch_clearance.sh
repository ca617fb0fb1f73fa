#!/usr/bin/env bash
# The "longer training" lever from scratch with the clearance reward that won as a fine-tune:
# PPO from a fresh policy for 800,000 steps (twice the shipped teacher's 400,000), the learning
# rate decaying from 3e-4 to 0, training worlds charging clearance_penalty 0.3 within 1.5 m
# (the first clearance round's terms). Checkpoints every 100,000 steps, chosen on 200
# validation worlds (seed 9), reported on 200 (seed 0), then flown on seed 6's 400 (where clear2
# and soup5 fly 0.9625). 52 min on this 2-core machine beside the test suite; kept as
# bench/teacher/teacher_scratch_clear.zip.
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs}
ciphernav train --timesteps 800000 --learning-rate 3e-4 --lr-final 0 --seed 700 \
  --train-reward clearance_penalty=0.3 --train-reward clearance_distance=1.5 \
  --checkpoint-every 100000 --validation-episodes 200 --eval-episodes 200 \
  --out "$OUT/teacher_scratch_clear"
mkdir -p "$OUT/tsel"
cp "$OUT/teacher_scratch_clear/teacher.zip" "$OUT/tsel/scratch_clear.zip"
ciphernav latency-sweep --policy "$OUT/tsel/scratch_clear.zip" --latencies 0 --episodes 400 \
  --seed 6 --json "$OUT/tsel/teacher_scratch_clear_seed6_400.json"
