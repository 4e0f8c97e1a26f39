#!/usr/bin/env bash
# Train the shipped residual PPO agents, each resumable (run the script again after an
# interruption): on the tuned heuristic (results/heuristic/heuristic-tuned.json, `gearshift
# tune`) at reach 0.4, runs/ppo-residual-tuned-reach0.4-s0 and -s1 side by side on the two
# cores (about 45 minutes for 2.5 M decisions each; the same command with
# `--timesteps 6800000` continues them to the shipped
# results/agents/ppo-residual-tuned-reach0.4-2h-s*, 1.9 h each in all).
# `--reach R` trains another reach instead (0.1: runs/ppo-residual-tuned-s*; other reaches:
# runs/ppo-residual-tuned-reachR-s*). `--hand` trains the earlier agents on the hand-set
# heuristic (runs/ppo-residual-s*: three seeds one after the other, about 33 minutes each).
# `--pool` fine-tunes a residual of reach 0.1 on the pool's base policy (results/pool, the
# nearest optimum's TVLQR), the critic first (200 k decisions with the actor frozen):
# runs/ppo-residual-pool-s0 and -s1 side by side, 7.5 M decisions each (about 2 h), keeping
# every checkpoint of the last 6 M, then `gearshift select` makes the checkpoint of least
# gap on 16 of the pool's points (each driven by the base from the other points) each run's
# model. Other arguments go to every `gearshift train`.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
if [[ "${1:-}" == "--hand" ]]; then
  shift
  for seed in 0 1 2; do
    .venv/bin/gearshift train --algo ppo --residual heuristic --timesteps 2500000 --seed "$seed" \
      --out "runs/ppo-residual-s$seed" --no-progress "$@"
  done
  exit 0
fi
if [[ "${1:-}" == "--pool" ]]; then
  shift
  pids=()
  for seed in 0 1; do
    .venv/bin/gearshift train --algo ppo --residual pool --residual-pool results/pool \
      --residual-scale 0.1 --critic-warmup 200000 --timesteps 7500000 --seed "$seed" \
      --keep-checkpoints 60 --out "runs/ppo-residual-pool-s$seed" --no-progress "$@" &
    pids+=($!)
  done
  for pid in "${pids[@]}"; do wait "$pid"; done
  for seed in 0 1; do .venv/bin/gearshift select "runs/ppo-residual-pool-s$seed"; done
  exit 0
fi
reach=$(.venv/bin/python -c "from agents.residual import SCALE; print(SCALE)")  # the default reach
if [[ "${1:-}" == "--reach" ]]; then
  reach=$2
  shift 2
fi
name="ppo-residual-tuned-reach$reach"
[[ "$reach" == "0.1" ]] && name="ppo-residual-tuned"
pids=()
for seed in 0 1; do
  .venv/bin/gearshift train --algo ppo --residual heuristic \
    --residual-gains results/heuristic/heuristic-tuned.json --residual-scale "$reach" \
    --timesteps 2500000 --seed "$seed" \
    --out "runs/$name-s$seed" --no-progress "$@" &
  pids+=($!)
done
for pid in "${pids[@]}"; do wait "$pid"; done
