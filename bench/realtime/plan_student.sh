#!/usr/bin/env bash
# The FHE-aware plan student (50 commands) and its DAgger round, as measured for the README's
# "Success against latency": two collections flown by the teacher, a first student grown from
# the shipped one, two collections flown by that student under 1.5-2.5 s latency and labelled
# by the teacher, the student retrained on all of it; then the latency sweep. About 70 min of
# CPU on this 2-core machine (the plan labels, 50 teacher steps each, dominate).
# The built-in teacher here is the one shipped until 2026-12-24, kept as
# bench/teacher/teacher_first.zip (the shipped teacher.zip is now bench/teacher/scratch_clearance.sh's).
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/rt}
T=bench/teacher/teacher_first.zip
mkdir -p "$OUT"
for s in 3000000 3100000; do
  ciphernav collect --policy $T --plan 50 --latency 0,0.5,1,2 --every 2 --steps 10000 \
    --seed $s --out "$OUT/r0_$s.npz"
done
ciphernav distill-fhe --teacher $T --out "$OUT/plan_r0" --data "$OUT/r0_3000000.npz" \
  --data "$OUT/r0_3100000.npz" --plan 50 --init src/ciphernav/assets/student_fhe.pt \
  --epochs 8 --latency 2 --episodes 100
for s in 3200000 3300000; do
  ciphernav collect --policy "$OUT/plan_r0/student_fhe.pt" --teacher $T --plan 50 \
    --latency 1.5,2,2.5 --every 2 --steps 8000 --seed $s --out "$OUT/r1_$s.npz"
done
ciphernav distill-fhe --teacher $T --out "$OUT/plan_r1" --data "$OUT/r0_3000000.npz" \
  --data "$OUT/r0_3100000.npz" --data "$OUT/r1_3200000.npz" --data "$OUT/r1_3300000.npz" \
  --plan 50 --init "$OUT/plan_r0/student_fhe.pt" --epochs 6 --latency 2 --episodes 100
ciphernav latency-sweep --policy $T --policy src/ciphernav/assets/student_fhe.pt \
  --policy "$OUT/plan_r1/student_fhe.pt" --episodes 100 --json "$OUT/latency_sweep.json"
