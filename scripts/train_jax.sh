#!/usr/bin/env bash
# PPO or SAC from scratch on the JAX learners (gearshift train --backend jax), seeds 0, 1 and 2
# of ALGO, two side by side, each pinned to one core with one XLA thread, for MINUTES each
# (default 110), with the settings of agents/hyperparams/jax_ALGO.json (its "source" says
# where they come from) on GearshiftRandom-v0's ranked reward at its decision rate. Each run's
# folder is runs/jax-ALGO-sS; its policy is copied into results/agents/jax-ALGO-sS (recorded in
# results/SHA256SUMS), which scripts/evaluate.sh scores. About 3 x MINUTES / 2 of wall time for three seeds.
#   bash scripts/train_jax.sh ALGO [MINUTES]
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
algo=${1:?ALGO: ppo or sac}
minutes=${2:-110}
settings="agents/hyperparams/jax_$algo.json"
every=$(.venv/bin/python -c "import json; print(json.load(open('$settings'))['decision_every'])")
hp=$(.venv/bin/python -c "import json; d = json.load(open('$settings')); print(json.dumps(d['hyperparameters']))")
run() {  # core seed
  local out="runs/jax-$algo-s$2"
  taskset -c "$1" .venv/bin/gearshift train --backend jax --algo "$algo" --seed "$2" \
    --env GearshiftRandom-v0 --env-kwargs "{\"decision_every\": $every}" --hyperparameters "$hp" \
    --minutes "$minutes" --out "$out" > "$out.log" 2>&1
  mkdir -p "results/agents/jax-$algo-s$2"
  cp "$out"/policy.npz "$out"/policy.json "$out"/run_card.json "$out"/learning_curve.csv \
    "results/agents/jax-$algo-s$2/"
  .venv/bin/gearshift verify --record "results/agents/jax-$algo-s$2" > /dev/null  # shipped on purpose
}
mkdir -p runs
(run 0 0; run 0 2) &
(run 1 1) &
wait
