#!/usr/bin/env bash
# Score the baselines and every shipped agent (results/agents/*) on evaluation protocol 1 and
# print the overview the README shows. J* of the default scenario is solved first if it is not
# cached (about 2 minutes); extra arguments go to every `gearshift evaluate` (--no-solve: flag
# the held-out J* not cached yet instead of solving them, which takes hours).
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg OMP_NUM_THREADS=1
.venv/bin/python -c "from baselines.expert import optimal_cost; optimal_cost()"
for policy in heuristic random ocp-replay results/agents/*/; do
  name=$(basename "$policy")
  .venv/bin/gearshift evaluate "$policy" --no-plots --out "results/evaluate/$name" "$@" > /dev/null
done
.venv/bin/python -c "from agents.evaluate import overview; print(overview('results/evaluate'))"
