#!/usr/bin/env bash
# The ablation of docs/agents.md ("From scratch"): PPO on the whole action (the shipped
# agents/hyperparams/ppo.yml; seed 0) with the ranked reward at one decision per 1, 5 and 10
# env steps, and the shaped reward at 5, each for MINUTES of wall time (default 25), two side
# by side on the two cores (about 55 min in all); then each run's newest checkpoint scored on
# evaluation protocol 1 and the learning curves drawn. Writes runs/scratch/* and
# results/learning/ (the curves, run cards and scores; ablation.png).
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg OMP_NUM_THREADS=1
minutes=${1:-25}
train() {  # NAME REWARD EVERY
  timeout --signal=TERM "$((minutes * 60))" .venv/bin/gearshift train --algo ppo \
    --env-kwargs "{\"reward\": \"$2\", \"decision_every\": $3}" --reward-transform none \
    --timesteps 1000000000 --checkpoint-every 200000 --seed 0 --out "runs/scratch/$1" \
    --no-progress || true  # the time limit interrupts it; the run keeps its checkpoint
}
train ppo-ranked-k5 ranked 5 & train ppo-shaped-k5 shaped 5 & wait
train ppo-ranked-k1 ranked 1 & train ppo-ranked-k10 ranked 10 & wait
for name in ppo-ranked-k1 ppo-ranked-k5 ppo-shaped-k5 ppo-ranked-k10; do
  model=$(ls runs/scratch/$name/checkpoints/model_*.zip | sort -t_ -k3 -n | tail -1)
  .venv/bin/gearshift evaluate "$model" --no-plots --out "runs/scratch/ev-$name" > /dev/null
  mkdir -p "results/learning/ablation/$name"
  cp "runs/scratch/$name/learning_curve.csv" "runs/scratch/$name/run_card.json" \
    "runs/scratch/ev-$name/summary.json" "runs/scratch/ev-$name/results.md" \
    "runs/scratch/ev-$name/results.csv" "results/learning/ablation/$name/"
done
.venv/bin/python -m agents.curves results/learning/ablation.png \
  "ranked, k=1=runs/scratch/ppo-ranked-k1" "ranked, k=5=runs/scratch/ppo-ranked-k5" \
  "shaped, k=5=runs/scratch/ppo-shaped-k5" "ranked, k=10=runs/scratch/ppo-ranked-k10" \
  --title "PPO from scratch (seed 0, $minutes min each, two side by side): reward and decision interval k"
.venv/bin/python -c "from agents.report import learning_table; print(learning_table('results/learning/ablation'))"
