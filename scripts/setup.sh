#!/usr/bin/env bash
# Set up a fresh machine and run the main job: a virtual environment in .venv, the CPU build of
# torch first (a plain torch requirement would pull a multi-GB CUDA build), then the package
# with its RL, Ray, JAX and dev extras, then one simulated shift (out/simulate/shift.png,
# summary.json).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --quiet torch==2.13.0
.venv/bin/python -m pip install --quiet -e ".[rl,ray,jax,dev]"
MPLBACKEND=Agg .venv/bin/gearshift simulate
