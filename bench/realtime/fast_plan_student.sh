#!/usr/bin/env bash
# The fast FHE-aware plan student (src/ciphernav/assets/realtime): the shape the cost model
# chose (bench/student_shapes.py: conv 16 filters 6x6 stride 4, fc1 64, no fc2; depth 5),
# distilled from the shipped teacher, grown to a plan of 20 commands, one DAgger round under
# 0.5-0.75 s latency; then the latency sweep. About 45 min on this 2-core machine.
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/fast}
T=src/ciphernav/assets/teacher.zip
SHAPE=(--filters 16 --kernel 6 --stride 4 --hidden 64 --no-fc2)
mkdir -p "$OUT"
# 1. the hold-last student: 300,000 teacher steps, 10 epochs (about 15 min)
ciphernav collect --policy $T --steps 300000 --seed 4000000 --out "$OUT/data_a.npz"
ciphernav distill-fhe --teacher $T --out "$OUT/a_probe" --data "$OUT/data_a.npz" "${SHAPE[@]}" \
  --epochs 10 --episodes 100
# 2. its plan of 20 commands from 40,000 teacher steps labelled with plans
for s in 4500000 4600000; do
  ciphernav collect --policy $T --plan 20 --latency 0,0.25,0.5,1 --every 2 --steps 20000 \
    --seed $s --out "$OUT/plan_r0_$s.npz"
done
ciphernav distill-fhe --teacher $T --out "$OUT/p0" --data "$OUT/plan_r0_4500000.npz" \
  --data "$OUT/plan_r0_4600000.npz" --plan 20 --init "$OUT/a_probe/student_fhe.pt" \
  --epochs 8 --latency 0.6 --episodes 100 --threads 2
# 3. one DAgger round: states the plan student visits at 0.5-0.75 s, labelled by the teacher
for s in 4700000 4800000; do
  ciphernav collect --policy "$OUT/p0/student_fhe.pt" --teacher $T --plan 20 \
    --latency 0.5,0.75 --every 2 --steps 12000 --seed $s --out "$OUT/plan_r1_$s.npz"
done
ciphernav distill-fhe --teacher $T --out "$OUT/p1" --data "$OUT/plan_r0_4500000.npz" \
  --data "$OUT/plan_r0_4600000.npz" --data "$OUT/plan_r1_4700000.npz" \
  --data "$OUT/plan_r1_4800000.npz" --plan 20 --init "$OUT/p0/student_fhe.pt" --epochs 6 \
  --latency 0.6 --episodes 100 --threads 2
# 4. success against latency, beside the teacher and the shipped student holding their command
ciphernav latency-sweep --policy $T --policy src/ciphernav/assets/student_fhe.pt \
  --policy "$OUT/a_probe/student_fhe.pt" --policy "$OUT/p1/student_fhe.pt" \
  --latencies 0,0.25,0.5,0.75,1,2,3 --episodes 100 --json "$OUT/latency_sweep.json"
