#!/usr/bin/env bash
# Train the shipped residual PPO agents (results/agents/ppo-residual-s*): three seeds, one after
# the other, each resumable (run the script again after an interruption). About 33 minutes per
# seed on these machines (measured with a second run beside it). Extra arguments go to every
# `gearshift train`.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
for seed in 0 1 2; do
  .venv/bin/gearshift train --algo ppo --residual heuristic --timesteps 2500000 --seed "$seed" \
    --out "runs/ppo-residual-s$seed" --no-progress "$@"
done
