#!/usr/bin/env bash
# The Student2 plan student (src/ciphernav/assets/realtime/student2_plan20.pt, a link to the
# shipped student2.pt, and its plan head student2_plan20_head.pt): Student2 as distilled, and
# the paper's 3-layer action head trained from its latent to the teacher's next 20 commands;
# one DAgger round under 0.4-0.6 s latency; h0 or h1 chosen on validation worlds (seed 9) at
# 0.5 s; then success against latency on evaluation worlds and one encrypted check. About
# 35 min on this 2-core machine (the encrypted check 16 GB: run nothing heavy beside it).
set -euo pipefail
export PATH="$PWD/.venv/bin:$PATH"  # run from the repository root after `make setup`
OUT=${OUT:-runs/s2plan}
T=src/ciphernav/assets/teacher.zip
S2=src/ciphernav/assets/student2.pt
mkdir -p "$OUT/sel"
# 1. 160,000 teacher-flown states labelled with the teacher's next 20 commands (the same files
#    as bench/realtime/fast_plan_student.sh's step 2: R0DIR=runs/fast reuses them)
R0DIR=${R0DIR:-$OUT}
R0=()
for s in 4500000 4600000 5300000 5400000 5500000 5600000 5700000 5800000; do
  [ -f "$R0DIR/plan_r0_$s.npz" ] || ciphernav collect --policy $T --plan 20 \
    --latency 0,0.25,0.5,1 --every 2 --steps 20000 --seed $s --out "$R0DIR/plan_r0_$s.npz"
  R0+=(--data "$R0DIR/plan_r0_$s.npz")
done
# 2. h0: the plan head on them; one DAgger round: 48,000 states h0 visits at 0.4-0.6 s
ciphernav plan-head --teacher $T --model $S2 "${R0[@]}" --plan 20 --latency 0.5 \
  --episodes 100 --out "$OUT/h0"
H0=()
for s in 4700000 4800000 4900000 5000000; do
  ciphernav collect --policy "$OUT/h0/student2_plan20.pt" --teacher $T --plan 20 \
    --latency 0.4,0.5,0.6 --every 2 --steps 12000 --seed $s --out "$OUT/plan_h0_$s.npz"
  H0+=(--data "$OUT/plan_h0_$s.npz")
done
ciphernav plan-head --teacher $T --model $S2 "${R0[@]}" "${H0[@]}" --plan 20 --latency 0.5 \
  --episodes 100 --out "$OUT/h1"
# 3. the choice on 200 validation worlds at 0.5 s (a tie goes to the later round)
for h in h0 h1; do
  cp "$OUT/$h/student2_plan20.pt" "$OUT/sel/s2_$h.pt"
  cp "$OUT/$h/student2_plan20_head.pt" "$OUT/sel/s2_${h}_head.pt"
done
ciphernav latency-sweep --policy "$OUT/sel/s2_h0.pt" --policy "$OUT/sel/s2_h1.pt" \
  --latencies 0.5 --episodes 200 --seed 9 --json "$OUT/sel/latency_sweep_selection_seed9.json"
# 4. success against latency (evaluation worlds), and the plan computed encrypted
ciphernav latency-sweep --policy $T --policy $S2 \
  --policy src/ciphernav/assets/realtime/student2_plan20.pt --latencies 0,0.25,0.5,1,2,3 \
  --episodes 100 --json bench/results/latency_sweep_student2_plan20.json
ciphernav fhe-eval --model src/ciphernav/assets/realtime/student2_plan20.pt --samples 2 \
  --cache-gb 2 --json bench/results/fhe_eval_student2_plan20.json
