#!/usr/bin/env bash
# Regenerate every committed result (README, docs/results.md and the other docs pages) and copy it under docs/
# (2 cores, no GPU).
#
#   scripts/reproduce.sh                 evaluate the shipped checkpoints (world model, SwingRL, Residual-RL)
#   RETRAIN_WM=1 scripts/reproduce.sh    first retrain the world model into checkpoints/wm_l4 (≈ 18 min)
#   RETRAIN_POLICIES=1 ...               first retrain SwingRL, Residual-RL and SwingRL --no-curriculum into
#                                        checkpoints/ (see STAGE_STEPS)
#   TRAIN_SEEDS=1 ...                    first train seeds 1 and 2 of both into checkpoints/seeds (≈ 4 h on 2 cores)
#   QUICK=1 scripts/reproduce.sh         16 episodes per cell in `swingrl reproduce` (minutes; not for docs/)
#
# The paper's experiments (Tables II-IV, Figs. 3-4) are one command, `swingrl reproduce`, whose records the
# result folders below (docs/results.md) reuse line for line instead of replaying them.
#
# Run it from a clean checkout: training records the git commit, and the documented numbers should come from one
# commit. Each step prints its wall time; raw outputs stay in results/ and runs/ (not committed).
set -euo pipefail
cd "$(dirname "$0")/.."
if ldconfig -p 2>/dev/null | grep -q libOSMesa; then export MUJOCO_GL="${MUJOCO_GL:-osmesa}"; fi
workers="${WORKERS:-2}"
stage_steps="${STAGE_STEPS:-1200000 800000}"   # the paper's schedule, as the shipped policies were trained

step() { echo; echo "== $*"; local t0=$SECONDS; "$@"; echo "   wall $((SECONDS - t0)) s"; }

if [[ "${RETRAIN_WM:-0}" == 1 ]]; then
  rm -f runs/wm_data_l3l4_final.npz  # recollect the training data with the current simulator
  step swingrl train-wm --level L3 L4 --episodes 120 --steps 1500 --max-minutes 30 \
    --dataset runs/wm_data_l3l4_final.npz --out checkpoints/wm_l4
fi
if [[ "${RETRAIN_POLICIES:-0}" == 1 ]]; then
  rm -rf runs/swingrl_s0 runs/residual-rl_s0
  # SwingRL keeps its checkpoint from the start of stage 2; Residual-RL starts its stage 2 from there.
  step swingrl train --method swingrl --seed 0 --stage-steps $stage_steps --out runs/swingrl_s0
  step swingrl train --method residual-rl --seed 0 --stage-steps $stage_steps --out runs/residual-rl_s0 \
    --init-from runs/swingrl_s0/checkpoint_at_stage2
  # Table III (a) "w/o curriculum": the same budget with stage 1 on its endpoint distribution.
  rm -rf runs/swingrl_no_curriculum_s0
  step swingrl train --method swingrl --no-curriculum --seed 0 --stage-steps $stage_steps \
    --out runs/swingrl_no_curriculum_s0
  rm -rf checkpoints/swingrl checkpoints/residual_rl checkpoints/swingrl_no_curriculum
  cp -r runs/swingrl_s0/policy checkpoints/swingrl
  cp -r runs/residual-rl_s0/policy checkpoints/residual_rl
  cp -r runs/swingrl_no_curriculum_s0/policy checkpoints/swingrl_no_curriculum
fi

if [[ "${TRAIN_SEEDS:-0}" == 1 ]]; then  # the report's Seeds section: mean ± std over seeds 0 (shipped), 1, 2
  step swingrl sweep --train.method swingrl --seeds 1 2 --out runs/sweep --publish checkpoints/seeds
  step swingrl sweep --train.method residual-rl --seeds 1 2 --out runs/sweep \
    --init-from 'runs/sweep/swingrl_s{seed}/checkpoint_at_stage2' --publish checkpoints/seeds
fi

rm -rf results/table2 results/learned results/wm_eval_l4
# Every experiment of the paper from the checkpoints above; rerunning resumes (records are kept per experiment).
quick=(); if [[ "${QUICK:-0}" == 1 ]]; then quick=(--quick); fi
step swingrl reproduce --out results/reproduce --workers "$workers" "${quick[@]}"
if [[ "${QUICK:-0}" == 1 ]]; then echo "QUICK=1: see results/reproduce/REPORT.md; docs/ left as it is"; exit 0; fi
mkdir -p docs/results/reproduce/fig4
cp results/reproduce/{REPORT.md,reproduce.json,fig3_energy.png} docs/results/reproduce/
cp results/reproduce/fig4/* docs/results/reproduce/fig4/ 2>/dev/null || true  # absent without OSMesa

# The classical table and learned table (docs/results.md) are views of the same records: take them from reproduce's.
mkdir -p results/table2 results/learned
grep -E '"method": "(pid|mpc|prior)", ' results/reproduce/table2/episodes.jsonl > results/table2/episodes.jsonl
grep -E '"method": "(pid|mpc|prior)", ' results/reproduce/table2/traces.jsonl > results/table2/traces.jsonl
step swingrl eval --methods pid mpc prior --levels L0 L1 L2 L3 L4 --episodes 256 --out results/table2 \
  --traces --workers "$workers"
step swingrl plot energy --results results/table2 --out docs/fig_energy.png
grep -E '"method": "(swingrl|residual-rl|prior|prior-wm)", "level": "L[1-4]"' results/reproduce/table2/episodes.jsonl \
  > results/learned/episodes.jsonl
step swingrl eval --methods swingrl swingrl-no-wm residual-rl prior prior-wm --levels L1 L2 L3 L4 --episodes 256 \
  --out results/learned --workers "$workers" --reference prior-wm
step swingrl eval-wm --level L4 --out results/wm_eval_l4
python scripts/wind_bands.py results/table2 --level L4 | tee docs/results/wind_bands_l4.md
python scripts/wind_bands.py results/learned --level L4 | tee -a docs/results/wind_bands_l4.md

mkdir -p docs/results/table2 docs/results/learned docs/results/wm_eval_l4
cp results/table2/{episodes.jsonl,summary.json,summary.md} docs/results/table2/
cp results/learned/{episodes.jsonl,summary.json,summary.md} docs/results/learned/
cp results/wm_eval_l4/{wm_eval.json,wm_eval.md} docs/results/wm_eval_l4/
cp results/wm_eval_l4/wm_eval.png docs/fig_wm_error_vs_age.png

# The iiwa14 arm (docs/arm.md): its own records, compared with the gantry's learned folder.
rm -rf results/arm
step swingrl eval --robot iiwa14 --methods prior prior-wm --levels L1 L2 L3 L4 --episodes 256 --workers "$workers" \
  --out results/arm
python scripts/arm_vs_gantry.py --arm results/arm --gantry results/learned --out results/arm/vs_gantry.md
mkdir -p docs/results/arm
cp results/arm/{episodes.jsonl,summary.json,summary.md,vs_gantry.md} docs/results/arm/
step python scripts/arm_in_episodes.py --method prior --level L4 --episodes 40 | tee docs/results/arm/limits_l4.txt

step python benchmarks/sim_speed.py --repeats 3 | tee docs/results/sim_speed.txt
step python benchmarks/eval_speed.py | tee docs/results/eval_speed.txt
step python benchmarks/wm_latency.py --checkpoint checkpoints/wm_l4 | tee docs/results/wm_latency.txt
step python benchmarks/train_speed.py | tee docs/results/train_speed.txt
step python benchmarks/arm_speed.py | tee docs/results/arm_speed.txt
echo; echo "done: docs/results/ and docs/*.png updated; put the new numbers into README.md and docs/*.md"
