#!/usr/bin/env bash
# The fast FHE-aware plan student (src/ciphernav/assets/realtime): the shape the cost model
# chose (bench/student_shapes.py: conv 16 filters 6x6 stride 4, fc1 64, no fc2; depth 5),
# distilled from the shipped teacher, grown to a plan of 20 commands, improved by DAgger under
# 0.4-0.75 s latency; the shipped one is q2, chosen among p1, q1 and q2 on validation worlds
# (seed 9); then the latency sweep on evaluation worlds. About 75 min on this 2-core machine.
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/fast}
T=src/ciphernav/assets/teacher.zip
SHAPE=(--filters 16 --kernel 6 --stride 4 --hidden 64 --no-fc2)
mkdir -p "$OUT"
plans() { for f in "$@"; do printf -- '--data %s ' "$OUT/$f.npz"; done; }
# 1. the hold-last student: 300,000 teacher steps, 10 epochs; then 300,000 more, 5 epochs on all
ciphernav collect --policy $T --steps 300000 --seed 4000000 --out "$OUT/data_a.npz"
ciphernav distill-fhe --teacher $T --out "$OUT/a_probe" --data "$OUT/data_a.npz" "${SHAPE[@]}" \
  --epochs 10 --episodes 100
ciphernav collect --policy $T --steps 300000 --seed 4100000 --out "$OUT/data_b.npz"
ciphernav distill-fhe --teacher $T --out "$OUT/a2" --data "$OUT/data_a.npz" \
  --data "$OUT/data_b.npz" --init "$OUT/a_probe/student_fhe.pt" --epochs 5 --episodes 100 \
  --threads 2
# 2. plans of 20 commands: 40,000 teacher-flown states labelled with the teacher's next 20
for s in 4500000 4600000; do
  ciphernav collect --policy $T --plan 20 --latency 0,0.25,0.5,1 --every 2 --steps 20000 \
    --seed $s --out "$OUT/plan_r0_$s.npz"
done
R0=(plan_r0_4500000 plan_r0_4600000)
# 3. DAgger: states a plan student visits flying under latency, labelled by the teacher.
#    states POLICY LATENCIES NAME SEED...: 12,000 states per seed -> $OUT/NAME_SEED.npz
states() {
  local policy=$1 lat=$2 name=$3; shift 3
  for s in "$@"; do
    ciphernav collect --policy "$OUT/$policy/student_fhe.pt" --teacher $T --plan 20 \
      --latency "$lat" --every 2 --steps 12000 --seed "$s" --out "$OUT/${name}_$s.npz"
  done
}
#    student NAME INIT EPOCHS LATENCY DATA...: the plan student grown from / trained on from INIT
student() {
  local name=$1 init=$2 epochs=$3 lat=$4; shift 4
  ciphernav distill-fhe --teacher $T --out "$OUT/$name" $(plans "$@") --plan 20 \
    --init "$OUT/$init/student_fhe.pt" --epochs "$epochs" --latency "$lat" --episodes 100 \
    --threads 2
}
#    two rounds of the first line (p0, p1, grown from a_probe), one of the second (q1, from a2)
student p0 a_probe 8 0.6 "${R0[@]}"
states p0 0.5,0.75 plan_r1 4700000 4800000
R1=("${R0[@]}" plan_r1_4700000 plan_r1_4800000)
student p1 p0 6 0.6 "${R1[@]}"
states p1 0.5,0.75 plan_r2 4900000 5000000
R2=("${R1[@]}" plan_r2_4900000 plan_r2_5000000)
student q1 a2 8 0.6 "${R2[@]}"
states q1 0.4,0.6 plan_q1 5100000 5200000
student q2 q1 6 0.5 "${R2[@]}" plan_q1_5100000 plan_q1_5200000
# 4. the choice, on validation worlds (seed 9, 200 of them) at 0.5 s
mkdir -p "$OUT/sel"
for m in p1 q1 q2; do cp "$OUT/$m/student_fhe.pt" "$OUT/sel/$m.pt"; done
ciphernav latency-sweep --policy "$OUT/sel/p1.pt" --policy "$OUT/sel/q1.pt" \
  --policy "$OUT/sel/q2.pt" --latencies 0.5 --episodes 200 --seed 9 \
  --json "$OUT/latency_sweep_selection_seed9.json"
# 5. success against latency on evaluation worlds, beside the teacher and the shipped student
ciphernav latency-sweep --policy $T --policy src/ciphernav/assets/student_fhe.pt \
  --policy "$OUT/a2/student_fhe.pt" --policy "$OUT/q2/student_fhe.pt" \
  --latencies 0,0.25,0.5,0.75,1,2,3 --episodes 100 --json "$OUT/latency_sweep.json"
