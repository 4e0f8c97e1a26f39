#!/usr/bin/env bash
# PPO and SAC from scratch through rl-zoo3's own command line with the shipped files
# (agents/hyperparams/*.yml), seeds 0, 1 and 2 of ALGO (default: ppo, then sac) side by side
# on the two cores for MINUTES of wall time each (default 22; rl-zoo3 saves the model when
# interrupted), each run imported as a run folder without pickles (python -m agents.zoo
# import) into results/agents/ALGO-scratch-sS, the folder the README's agent table reads
# (scored by scripts/evaluate.sh). Zoo logs in runs/zoo/. About 45 min for both algorithms.
#   bash scripts/train_scratch.sh [MINUTES] [ALGO...]
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg OMP_NUM_THREADS=1
minutes=${1:-22}
shift || true
algos=("${@:-ppo sac}")
mkdir -p runs/zoo
for algo in ${algos[*]}; do
  for seed in 0 1 2; do
    log="runs/zoo/$algo-s$seed"
    rm -rf "$log"  # a zoo run does not resume: each seed starts afresh
    timeout --signal=INT "$((minutes * 60))" .venv/bin/python -m rl_zoo3.train --algo "$algo" \
      --env GearshiftRandom-v0 --gym-packages gearshift_env \
      --conf-file "agents/hyperparams/$algo.yml" -n 1000000000 --seed "$seed" \
      --eval-freq -1 -f "$log" > "$log.log" 2>&1 &
  done
  wait
  for seed in 0 1 2; do
    .venv/bin/python -m agents.zoo import "runs/zoo/$algo-s$seed/$algo/GearshiftRandom-v0_1" \
      "results/agents/$algo-scratch-s$seed"
  done
done
