#!/usr/bin/env bash
# The PyFlyt pipeline of src/ciphernav/assets/pyflyt (teacher.zip, student_fhe_plan20.pt and
# programs/student_fhe_pyflyt_plan20): the shipped built-in teacher fine-tuned in PyFlyt, the
# fast FHE-aware student's shape (bench/student_shapes.py) distilled there from it, first with
# one command, then as a plan of 20 commands labelled by the teacher's own PyFlyt flights; the
# plan student chosen on validation worlds (seed 9); then the encrypted flight, served. About
# 90 min on this 2-core machine (the training 5-10 min, its validation 10-15 min, each
# distillation 2-4 min plus its closed-loop check, the encrypted flight 15-20 min).
# INIT is the built-in teacher it starts from (the shipped one, made by
# bench/teacher/scratch_clearance.sh); FAST the built-in fast student line
# (bench/realtime/fast_plan_student.sh) whose one-command student a2 starts the PyFlyt one.
# Each step is skipped when its output is there, so an interrupted run goes on where it stopped.
# (The PyFlyt models shipped until 2026-12-24 came from the first built-in teacher,
# INIT=bench/teacher/teacher_first.zip, with OUT=runs/pf2 and FAST=runs/fast.)
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/pf3}
INIT=${INIT:-src/ciphernav/assets/teacher.zip}
FAST=${FAST:-runs/fast2}
SHAPE=(--filters 16 --kernel 6 --stride 4 --hidden 64 --no-fc2)
mkdir -p "$OUT"
data() { for f in "$@"; do printf -- '--data %s ' "$OUT/$f.npz"; done; }
# 1. the teacher: PPO in PyFlyt from the built-in teacher, BatchNorm statistics frozen, the
#    critic's loss kept off the shared trunk, exploration std 0.22; checkpoint by validation
[ -f "$OUT/teacher/teacher.zip" ] || ciphernav train --env pyflyt --init "$INIT" --freeze-norm \
  --detach-critic --init-log-std -1.5 --n-envs 8 --learning-rate 3e-5 --lr-final 0 \
  --timesteps 40960 --checkpoint-every 10240 --validation-episodes 100 --eval-episodes 100 \
  --out "$OUT/teacher"
T=$OUT/teacher/teacher.zip
# 2. the one-command student: 40,000 teacher steps in PyFlyt, from the built-in fast student a2
#    (bench/realtime/fast_plan_student.sh), 4 epochs, then 8 more
for s in 1100000 1200000; do
  [ -f "$OUT/data_$s.npz" ] || ciphernav collect --env pyflyt --policy "$T" --steps 20000 --seed $s --out "$OUT/data_$s.npz" &
done
wait
[ -f "$OUT/a/student_fhe.pt" ] || ciphernav distill-fhe --env pyflyt --teacher "$T" --out "$OUT/a" $(data data_1100000 data_1200000) \
  --init "$FAST/a2/student_fhe.pt" "${SHAPE[@]}" --epochs 4 --episodes 50
[ -f "$OUT/a8/student_fhe.pt" ] || ciphernav distill-fhe --env pyflyt --teacher "$T" --out "$OUT/a8" $(data data_1100000 data_1200000) \
  --init "$OUT/a/student_fhe.pt" "${SHAPE[@]}" --epochs 8 --episodes 50
# 3. plans of 20 commands: 36,000 states of the teacher's own PyFlyt flights, each labelled
#    with the 20 commands it then flew (PyFlyt's world cannot be copied: no DAgger there)
for s in 1300000 1400000 1500000; do
  [ -f "$OUT/plans_$s.npz" ] || ciphernav collect --env pyflyt --policy "$T" --plan 20 --every 2 --steps 12000 --seed $s \
    --out "$OUT/plans_$s.npz"
done
P=(plans_1300000 plans_1400000 plans_1500000)
[ -f "$OUT/p/student_fhe.pt" ] || ciphernav distill-fhe --env pyflyt --teacher "$T" --out "$OUT/p" $(data plans_1300000) --plan 20 \
  --init src/ciphernav/assets/realtime/student_fhe_plan20.pt "${SHAPE[@]}" --epochs 8 \
  --latency 0.5 --episodes 50
[ -f "$OUT/p2/student_fhe.pt" ] || ciphernav distill-fhe --env pyflyt --teacher "$T" --out "$OUT/p2" $(data "${P[@]}") --plan 20 \
  --init "$OUT/p/student_fhe.pt" "${SHAPE[@]}" --epochs 8 --latency 0.5 --episodes 50
[ -f "$OUT/pa/student_fhe.pt" ] || ciphernav distill-fhe --env pyflyt --teacher "$T" --out "$OUT/pa" $(data "${P[@]}") --plan 20 \
  --init "$OUT/a8/student_fhe.pt" "${SHAPE[@]}" --epochs 8 --latency 0.5 --episodes 50
# 4. the choice, on 100 validation worlds (seed 9), at 0.5 s and in lockstep; ties go to the later
for m in p p2 pa; do
  for lat in 0.5 0; do
    [ -f "$OUT/sel_${m}_seed9_lat$lat.json" ] || ciphernav evaluate --env pyflyt --policy "$OUT/$m/student_fhe.pt" --episodes 100 --seed 9 \
      --latency $lat --json "$OUT/sel_${m}_seed9_lat$lat.json"
  done
done
# 5. encrypted, latency-honest, served: enrol a drone (ciphernav enroll), then
#    ciphernav serve --drones DRONES.json --models "$OUT/programs" --threads 2 &
#    ciphernav fly --env pyflyt --server http://127.0.0.1:8765 --credentials D1.drone.json \
#      --episodes 50 --latency measured --json fly.json --gif fly.gif
#    CHOSEN names the student step 4 chose (p2 for the models of the first built-in teacher).
mkdir -p "$OUT/programs"
rm -rf "$OUT/programs/student_fhe_pyflyt_plan20"
cp -r "$OUT/${CHOSEN:-p2}/program" "$OUT/programs/student_fhe_pyflyt_plan20"
