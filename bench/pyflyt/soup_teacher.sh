#!/usr/bin/env bash
# A PyFlyt teacher as a weight average (bench/teacher/soup.py): the shipped PyFlyt teacher's
# fine-tune (fast_plan_student.sh step 1) again at two more training seeds (100, 200), each run's
# checkpoint chosen on validation worlds (seed 9) as before, then the uniform soup of the
# three chosen teachers (the shipped one included), flown on the evaluation worlds of seed 0
# (the 100) and the fresh sets of seeds 2 and 3 on which the shipped PyFlyt teacher
# flew 0.87 and 0.81. About 45 min on this 2-core machine, both runs at once.
# The built-in teacher here is the one shipped until 2026-12-24, kept as
# bench/teacher/teacher_first.zip (the shipped teacher.zip is now bench/teacher/scratch_clearance.sh's).
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/pfsoup}
mkdir -p "$OUT"
run() {
  ciphernav train --env pyflyt --init bench/teacher/teacher_first.zip --freeze-norm \
    --detach-critic --init-log-std -1.5 --n-envs 8 --learning-rate 3e-5 --lr-final 0 \
    --timesteps 40960 --checkpoint-every 10240 --validation-episodes 100 --eval-episodes 100 \
    --seed "$1" --out "$OUT/teacher_s$1"
}
run 100 &
run 200
wait
python bench/teacher/soup.py --teacher src/ciphernav/assets/pyflyt/teacher.zip \
  --teacher "$OUT/teacher_s100/teacher.zip" --teacher "$OUT/teacher_s200/teacher.zip" \
  --out "$OUT/soup.zip"
for s in 0 2 3; do
  ciphernav evaluate --env pyflyt --policy "$OUT/soup.zip" --episodes 100 --seed $s \
    --json "$OUT/evaluate_soup_seed$s.json"
done
