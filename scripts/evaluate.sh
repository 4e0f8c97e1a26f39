#!/usr/bin/env bash
# Score the baselines and every shipped agent (results/agents/*) on evaluation protocol 1 and
# print the overview the README shows. J* comes from the solution cache; extra arguments go to
# every `gearshift evaluate` (e.g. --no-solve: flag a J* not cached yet instead of solving it).
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg OMP_NUM_THREADS=1
for policy in heuristic random ocp-replay results/agents/*/; do
  name=$(basename "$policy")
  .venv/bin/gearshift evaluate "$policy" --no-plots --out "results/evaluate/$name" "$@" > /dev/null
done
.venv/bin/python -c "from agents.evaluate import overview; print(overview('results/evaluate'))"
