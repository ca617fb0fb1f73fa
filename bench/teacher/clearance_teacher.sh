#!/usr/bin/env bash
# A stronger teacher by a reward term (the real-time issue's teacher lever): PPO fine-tunes of
# the shipped teacher whose training worlds penalise flying close to obstacles more than the
# default world does (clearance_penalty 0.1 within 1.0 m). Each round starts from the last
# round's teacher, 200,000 steps, the learning rate decaying from 1e-4 to 0, BatchNorm fixed;
# `train` keeps the checkpoint that flies best on 200 validation worlds (seed 9) and reports
# 200 evaluation worlds (seed 0). The rounds are compared on 400 worlds of seed 6, and the
# chosen teacher is reported on 400 fresh worlds of seed 7, which nothing above used. About
# 25 min a round, two rounds at a time on this 2-core machine.
# The built-in teacher here is the one shipped until 2026-12-24, kept as
# bench/teacher/teacher_first.zip (the shipped teacher.zip is now bench/teacher/scratch_clearance.sh's).
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs}
FT=(--freeze-norm --learning-rate 1e-4 --lr-final 0 --timesteps 200000 --checkpoint-every 25000
    --validation-episodes 200 --eval-episodes 200)
# round NAME INIT SEED PENALTY DISTANCE
round() {
  ciphernav train --init "$2" "${FT[@]}" --seed "$3" --train-reward clearance_penalty="$4" \
    --train-reward clearance_distance="$5" --out "$OUT/teacher_ft_$1"
}
round clear bench/teacher/teacher_first.zip 0 0.3 1.5
round clear2 "$OUT/teacher_ft_clear/teacher.zip" 100 0.5 2.0 &
round clearlong "$OUT/teacher_ft_clear/teacher.zip" 100 0.3 1.5
wait
round clear3 "$OUT/teacher_ft_clear2/teacher.zip" 200 0.8 2.5 &
round clear2long "$OUT/teacher_ft_clear2/teacher.zip" 200 0.5 2.0
wait
# the curriculum lever, for comparison: half the training worlds hard, default reward
ciphernav train --init bench/teacher/teacher_first.zip "${FT[@]}" --train-difficulty medium \
  --train-difficulty hard --out "$OUT/teacher_ft_hardmix"
mkdir -p "$OUT/tsel"
for r in clear clear2 clearlong clear3 clear2long hardmix; do
  cp "$OUT/teacher_ft_$r/teacher.zip" "$OUT/tsel/$r.zip"
done
cp bench/teacher/teacher_first.zip "$OUT/tsel/shipped.zip"
ciphernav latency-sweep $(for r in shipped clear clear2 clearlong clear3 clear2long hardmix; do
  printf -- '--policy %s ' "$OUT/tsel/$r.zip"; done) --latencies 0 --episodes 400 --seed 6 \
  --json "$OUT/tsel/teachers_seed6_400.json"
