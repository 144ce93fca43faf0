#!/usr/bin/env bash
# Regenerate every result the README shows and copy it under docs/ (about 13 min on 2 cores, no GPU).
#
#   scripts/reproduce.sh            evaluate with the shipped checkpoints/wm_l4
#   RETRAIN_WM=1 scripts/reproduce.sh   first retrain the world model into checkpoints/wm_l4 (+ 7 min)
#
# Run it from a clean checkout: train-wm records the git commit, and the README's numbers should come from
# one commit. Each step prints its wall time; raw outputs stay in results/ (not committed).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-osmesa}"
workers="${WORKERS:-2}"

step() { echo; echo "== $*"; local t0=$SECONDS; "$@"; echo "   wall $((SECONDS - t0)) s"; }

if [[ "${RETRAIN_WM:-0}" == 1 ]]; then
  rm -f runs/wm_data_l3l4_final.npz  # recollect the training data with the current simulator
  step swingrl train-wm --level L3 L4 --episodes 120 --steps 1500 --dataset runs/wm_data_l3l4_final.npz \
    --out checkpoints/wm_l4
fi

rm -rf results/table2 results/wm_vs_holdlast results/wm_eval_l4
step swingrl eval --methods pid mpc prior --levels L0 L1 L2 L3 L4 --episodes 256 --out results/table2 \
  --traces --workers "$workers"
step swingrl plot energy --results results/table2 --out docs/fig_energy.png
step swingrl eval --methods prior prior-wm --levels L3 L4 --episodes 256 --out results/wm_vs_holdlast \
  --workers "$workers"
step swingrl eval-wm --level L4 --out results/wm_eval_l4

mkdir -p docs/results/table2 docs/results/wm_vs_holdlast docs/results/wm_eval_l4
cp results/table2/{episodes.jsonl,summary.json,summary.md} docs/results/table2/
cp results/wm_vs_holdlast/{summary.json,summary.md} docs/results/wm_vs_holdlast/
cp results/wm_eval_l4/{wm_eval.json,wm_eval.md} docs/results/wm_eval_l4/
cp results/wm_eval_l4/wm_eval.png docs/fig_wm_error_vs_age.png

step python benchmarks/sim_speed.py --repeats 7 | tee docs/results/sim_speed.txt
step python benchmarks/eval_speed.py | tee docs/results/eval_speed.txt
step python benchmarks/wm_latency.py --checkpoint checkpoints/wm_l4 | tee docs/results/wm_latency.txt
echo; echo "done: docs/results/ and docs/*.png updated; put the new numbers into README.md"
