#!/usr/bin/env bash
# The fast FHE-aware plan student (src/ciphernav/assets/realtime): the shape the cost model
# chose (bench/student_shapes.py: conv 16 filters 6x6 stride 4, fc1 64, no fc2; depth 5),
# distilled from the shipped teacher, grown to a plan of 20 commands, improved by two DAgger
# rounds under 0.4-0.75 s latency, a line w on four times the labels and a line f whose DAgger
# labels start from where the drone is when an answer lands (f1, f2; f3's states flown with
# catch-up); the shipped one is chosen among them on validation worlds (seed 9, 200 at 0.5 s).
# About 100 min on this 2-core machine.
# (The first teacher's student also had a line p0-p2 grown from a_probe; it lost to the a2
# line, so this recipe trains the a2 line only.)
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/fast}
T=src/ciphernav/assets/teacher.zip
SHAPE=(--filters 16 --kernel 6 --stride 4 --hidden 64 --no-fc2)
THREADS=${THREADS:-2}
mkdir -p "$OUT"
plans() { for f in "$@"; do printf -- '--data %s ' "$OUT/$f.npz"; done; }
# Each step is skipped when its output is there, so an interrupted run goes on where it stopped.
# 1. the hold-last student: 300,000 teacher steps, 10 epochs; then 300,000 more, 5 epochs on all
[ -f "$OUT/data_a.npz" ] || ciphernav collect --policy $T --steps 300000 --seed 4000000 \
  --out "$OUT/data_a.npz"
[ -f "$OUT/a_probe/program/program.json" ] || ciphernav distill-fhe --teacher $T --out "$OUT/a_probe" \
  --data "$OUT/data_a.npz" "${SHAPE[@]}" --epochs 10 --episodes 100 --threads "$THREADS"
[ -f "$OUT/data_b.npz" ] || ciphernav collect --policy $T --steps 300000 --seed 4100000 \
  --out "$OUT/data_b.npz"
[ -f "$OUT/a2/program/program.json" ] || ciphernav distill-fhe --teacher $T --out "$OUT/a2" \
  --data "$OUT/data_a.npz" --data "$OUT/data_b.npz" --init "$OUT/a_probe/student_fhe.pt" \
  --epochs 5 --episodes 100 --threads "$THREADS"
# 2. plans of 20 commands: 160,000 teacher-flown states labelled with the teacher's next 20,
#    20,000 per seed; the q line trains on the first two seeds' (R0), the w and f lines on all (W0)
W0=()
for s in 4500000 4600000 5300000 5400000 5500000 5600000 5700000 5800000; do
  [ -f "$OUT/plan_r0_$s.npz" ] || ciphernav collect --policy $T --plan 20 \
    --latency 0,0.25,0.5,1 --every 2 --steps 20000 --seed $s --out "$OUT/plan_r0_$s.npz"
  W0+=("plan_r0_$s")
done
R0=("${W0[@]:0:2}")
# 3. DAgger: states a plan student visits flying under latency, labelled by the teacher.
#    states POLICY LATENCIES NAME SEED...: 12,000 states per seed -> $OUT/NAME_SEED.npz
#    (FROM_ARRIVAL=--from-arrival: each label starts from where the drone is when the answer lands;
#    CATCH=--catch-up: the drone catches up with late plans, as it has flown since 2026-12-24
#    18:30 UTC; the rounds made before that fly without)
states() {
  local policy=$1 lat=$2 name=$3; shift 3
  for s in "$@"; do
    [ -f "$OUT/${name}_$s.npz" ] || ciphernav collect --policy "$OUT/$policy/student_fhe.pt" \
      --teacher $T --plan 20 --latency "$lat" --every 2 --steps 12000 --seed "$s" \
      ${FROM_ARRIVAL:-} ${CATCH:---no-catch-up} --out "$OUT/${name}_$s.npz"
  done
}
#    student NAME INIT EPOCHS LATENCY DATA...: the plan student grown from / trained on from INIT
student() {
  local name=$1 init=$2 epochs=$3 lat=$4; shift 4
  [ -f "$OUT/$name/program/program.json" ] && return
  ciphernav distill-fhe --teacher $T --out "$OUT/$name" $(plans "$@") --plan 20 \
    --init "$OUT/$init/student_fhe.pt" --epochs "$epochs" --latency "$lat" --episodes 100 \
    --threads "$THREADS"
}
student q0 a2 8 0.6 "${R0[@]}"
states q0 0.5,0.75 plan_q0 4700000 4800000
R1=("${R0[@]}" plan_q0_4700000 plan_q0_4800000)
student q1 q0 6 0.6 "${R1[@]}"
states q1 0.4,0.6 plan_q1 5100000 5200000
student q2 q1 6 0.5 "${R1[@]}" plan_q1_5100000 plan_q1_5200000
# 4. a line with four times the labels (w): all 160,000 teacher-flown plan labels, and two
#    DAgger rounds of 48,000 states each at 0.4-0.6 s
student w0 a2 8 0.5 "${W0[@]}"
states w0 0.4,0.5,0.6 plan_w0 5900000 6000000 6100000 6200000
W1=("${W0[@]}" plan_w0_5900000 plan_w0_6000000 plan_w0_6100000 plan_w0_6200000)
student w1 w0 6 0.5 "${W1[@]}"
states w1 0.4,0.5,0.6 plan_w1 6300000 6400000 6500000 6600000
student w2 w1 6 0.5 "${W1[@]}" plan_w1_6300000 plan_w1_6400000 plan_w1_6500000 plan_w1_6600000
# 5. the f line: w0's two DAgger rounds again (the same worlds), labelled from arrival
FROM_ARRIVAL=--from-arrival states w0 0.4,0.5,0.6 plan_f0 5900000 6000000 6100000 6200000
F1=("${W0[@]}" plan_f0_5900000 plan_f0_6000000 plan_f0_6100000 plan_f0_6200000)
student f1 w0 6 0.5 "${F1[@]}"
FROM_ARRIVAL=--from-arrival states f1 0.4,0.5,0.6 plan_f1 6300000 6400000 6500000 6600000
F2=("${F1[@]}" plan_f1_6300000 plan_f1_6400000 plan_f1_6500000 plan_f1_6600000)
student f2 f1 6 0.5 "${F2[@]}"
# 6. a third round from arrival (f3), its states flown with catch-up at 0.3-0.5 s (what an
#    encrypted decision takes on the quiet machine: median 0.31-0.35 s, p95 0.47-0.48 s)
CATCH=--catch-up FROM_ARRIVAL=--from-arrival states f2 0.3,0.4,0.5 plan_f2 6700000 6800000 \
  6900000 7000000
student f3 f2 6 0.4 "${F2[@]}" plan_f2_6700000 plan_f2_6800000 plan_f2_6900000 plan_f2_7000000
# 7. the choice, on validation worlds (seed 9, 200 of them) at 0.5 s
mkdir -p "$OUT/sel"
M=(q0 q1 q2 w0 w1 w2 f1 f2 f3)
for m in "${M[@]}"; do cp "$OUT/$m/student_fhe.pt" "$OUT/sel/$m.pt"; done
ciphernav latency-sweep $(for m in "${M[@]}"; do printf -- '--policy %s ' "$OUT/sel/$m.pt"; done) \
  --latencies 0.5 --episodes 200 --seed 9 --json "$OUT/latency_sweep_selection_seed9.json"
