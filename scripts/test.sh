#!/usr/bin/env bash
# The test command: lint, type check, the docs site (a broken link fails), then the default test
# suite. `bash scripts/test.sh --slow`: the slow tests alone (the faults that build the NLP,
# the two-descent OCP check, the gradient through a shift, the Ray multistart, ...).
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg OMP_NUM_THREADS=1
# the suite's NLP library at -O0: compiled in under 2 min of a fresh machine's time, not 15
export GEARSHIFT_NLP_OPT="${GEARSHIFT_NLP_OPT:--O0}"
if [[ "${1:-}" == "--slow" ]]; then
  shift
  # a few long tests, most in one file: spread test by test over both cores
  exec .venv/bin/python -m pytest -q -m slow -n 2 --dist load --durations=10 "$@"
fi
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
site=$(mktemp -d)
trap 'rm -rf "$site"' EXIT
NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --quiet --site-dir "$site"
# both cores, a test file per worker (its module fixtures built once); the ten slowest named
.venv/bin/python -m pytest -q -m "not slow" -n 2 --dist loadfile --durations=10 "$@"
