#!/usr/bin/env bash
# The shipped hold-last students distilled from the shipped teacher (src/ciphernav/assets):
# the FHE-aware student (student_fhe.pt, its Program) on 660,000 collected steps, then
# Student1, Student2 and the action heads (student1.pt, student2.pt, *_head.pt) on 360,000 of
# them. It shares the first 300,000-step file of bench/realtime/fast_plan_student.sh
# ($FAST/data_a.npz; whichever script runs first collects it). 96 min on this 2-core machine
# beside that script.
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/students}
FAST=${FAST:-runs/fast}
T=src/ciphernav/assets/teacher.zip
mkdir -p "$OUT"
# 1. 360,000 teacher steps from three disjoint ranges of training worlds
for s in 100000 200000 300000; do
  [ -f "$OUT/data_$s.npz" ] || ciphernav collect --policy $T --steps 120000 --seed $s \
    --out "$OUT/data_$s.npz"
done
D=(--data "$OUT/data_100000.npz" --data "$OUT/data_200000.npz" --data "$OUT/data_300000.npz")
# 2. the FHE-aware student (conv 20 filters 8x8, fc1 256, fc2 64; depth 8) on those and data_a
mkdir -p "$FAST"
[ -f "$FAST/data_a.npz" ] || ciphernav collect --policy $T --steps 300000 --seed 4000000 \
  --out "$FAST/data_a.npz"
ciphernav distill-fhe --teacher $T --out "$OUT/fhe" "${D[@]}" --data "$FAST/data_a.npz" \
  --hidden 256 --epochs 10 --threads 1
# 3. Student1 and Student2 (the paper's shapes; Student2 256 features, trunk 64) and the heads
ciphernav distill --teacher $T --out "$OUT/paper" "${D[@]}" --candidates 256:64
