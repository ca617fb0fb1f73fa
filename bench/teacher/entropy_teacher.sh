#!/usr/bin/env bash
# A stronger teacher by an entropy schedule (the real-time issue's last unmeasured teacher
# lever): PPO fine-tunes of the best clearance teacher (bench/teacher/teacher_clear2.zip, from
# clearance_teacher.sh) in the same training worlds (clearance_penalty 0.5 within 2.0 m), the
# same recipe, plus an entropy bonus that decays linearly to 0 over the run. Without the
# bonus, this round (clear2long, seed 200) lost: 0.905 / 0.90. Compared on 400 worlds of
# seed 6 with the shipped teacher and clear2; a winner is reported on 400 fresh worlds of
# seed 8, which nothing here used. About 30 min, both rounds at once on this 2-core machine.
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs}
FT=(--freeze-norm --learning-rate 1e-4 --lr-final 0 --timesteps 200000 --checkpoint-every 25000
    --validation-episodes 200 --eval-episodes 200 --train-reward clearance_penalty=0.5
    --train-reward clearance_distance=2.0)
# round NAME ENT_COEF
round() {
  ciphernav train --init bench/teacher/teacher_clear2.zip "${FT[@]}" --seed 300 \
    --ent-coef "$2" --ent-coef-final 0 --out "$OUT/teacher_ft_$1"
}
round ent10 0.01 &
round ent3 0.003
wait
mkdir -p "$OUT/tsel"
for r in ent10 ent3; do cp "$OUT/teacher_ft_$r/teacher.zip" "$OUT/tsel/$r.zip"; done
cp src/ciphernav/assets/teacher.zip "$OUT/tsel/shipped.zip"
cp bench/teacher/teacher_clear2.zip "$OUT/tsel/clear2.zip"
ciphernav latency-sweep $(for r in shipped clear2 ent10 ent3; do
  printf -- '--policy %s ' "$OUT/tsel/$r.zip"; done) --latencies 0 --episodes 400 --seed 6 \
  --json "$OUT/tsel/teachers_entropy_seed6_400.json"
