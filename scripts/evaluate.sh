#!/usr/bin/env bash
# Score the baselines (the tuned heuristic of results/heuristic/ too, the base policy
# interpolated from the pool of optima in results/pool/) and every shipped agent
# (results/agents/*) on evaluation protocol 1 and print the README's table of approaches, then
# docs/agents.md's of every policy. J* comes from results/jstar/, the protocol's optima as
# shipped (valid while the model and OCP sources are those they were solved with: the file names
# carry that hash); a J* missing there is flagged, not solved. Extra arguments go to every
# `gearshift evaluate` (--solve: solve a missing J* into results/jstar, up to 6 min each).
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg OMP_NUM_THREADS=1
jstar=results/jstar
for policy in heuristic results/heuristic/heuristic-tuned.json random ocp-replay results/pool \
  results/agents/*/; do
  name=$(basename "$policy" .json)
  [ "$policy" = results/pool ] && name=pool-base
  .venv/bin/gearshift evaluate "$policy" --no-plots --jstar-cache "$jstar" \
    --out "results/evaluate/$name" "$@" > /dev/null
done
.venv/bin/python -c "from agents.report import approaches, overview
print(approaches('results/evaluate')); print(); print(overview('results/evaluate'))"
