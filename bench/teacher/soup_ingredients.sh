#!/usr/bin/env bash
# More fine-tunes of the clearance teacher for a weight average ("model soup", Wortsman et al.
# 2022: fine-tunes of one network average into one network that flies better than each):
# the entropy_teacher.sh round ent3 again at two more training seeds. About 13 min, both at
# once on this 2-core machine.
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs}
FT=(--freeze-norm --learning-rate 1e-4 --lr-final 0 --timesteps 200000 --checkpoint-every 25000
    --validation-episodes 200 --eval-episodes 200 --train-reward clearance_penalty=0.5
    --train-reward clearance_distance=2.0 --ent-coef 0.003 --ent-coef-final 0)
ciphernav train --init bench/teacher/teacher_clear2.zip "${FT[@]}" --seed 400 \
  --out "$OUT/teacher_ft_ent3b" &
ciphernav train --init bench/teacher/teacher_clear2.zip "${FT[@]}" --seed 500 \
  --out "$OUT/teacher_ft_ent3c"
wait
