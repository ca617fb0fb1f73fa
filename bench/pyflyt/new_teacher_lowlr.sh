#!/usr/bin/env bash
# A PyFlyt teacher from the shipped built-in teacher (since 2026-12-24; zero-shot 0.91 of the
# issue's 100 PyFlyt worlds): the shipped PyFlyt recipe (fast_plan_student.sh step 1) at a third
# of its learning rate and half its steps, so that PPO moves the policy less from where it
# already flies well. Checkpoints chosen on 100 validation worlds (seed 9), reported on the
# issue's 100 (seed 0). About 15 min on this 2-core machine.
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/pyflyt_ft_t2}
ciphernav train --env pyflyt --init src/ciphernav/assets/teacher.zip --freeze-norm \
  --detach-critic --init-log-std -1.5 --n-envs 8 --learning-rate 1e-5 --lr-final 0 \
  --timesteps 20480 --checkpoint-every 10240 --validation-episodes 100 --eval-episodes 100 \
  --seed 800 --out "$OUT"
