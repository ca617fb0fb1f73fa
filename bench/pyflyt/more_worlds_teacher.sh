#!/usr/bin/env bash
# Two untried PyFlyt teacher levers (src/ciphernav/assets/pyflyt/README.md): the shipped PyFlyt
# teacher's fine-tune (fast_plan_student.sh step 1) with 16 worlds per rollout instead of 8
# (the same 40,960 steps: more worlds, half as long each), and with 16 worlds at less
# exploration noise (log std -2.0 instead of -1.5). Checkpoints chosen on 100 validation worlds
# (seed 9), reported on the 100 (seed 0). About 20 min, both at once.
# The built-in teacher here is the one shipped until 2026-12-24, kept as
# bench/teacher/teacher_first.zip (the shipped teacher.zip is now bench/teacher/scratch_clearance.sh's).
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/pfmore}
run() {
  ciphernav train --env pyflyt --init bench/teacher/teacher_first.zip --freeze-norm \
    --detach-critic --init-log-std "$2" --n-envs 16 --learning-rate 3e-5 --lr-final 0 \
    --timesteps 40960 --checkpoint-every 10240 --validation-episodes 100 --eval-episodes 100 \
    --seed 300 --out "$OUT/$1"
}
run envs16 -1.5 &
run envs16_std2 -2.0
wait
