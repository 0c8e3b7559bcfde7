#!/usr/bin/env bash
# Regenerate the stable-baselines3 fixtures of the Rust SB3 zip reader. Run BY HAND only, never in CI:
# it downloads several GB (torch's PyPI wheel brings the CUDA libraries along, though all runs on the CPU)
# and trains eight tiny policies (about 2-3 minutes on one core).
# Usage: scripts/sb3-fixtures.sh [OUT_DIR]   (default crates/aim-learn/tests/fixtures/sb3)
# The venv is target/sb3-venv (ignored by git; delete it afterwards, it is about 6 GB). The versions are
# pinned to those that made the committed fixtures; see the README in the fixtures folder.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-crates/aim-learn/tests/fixtures/sb3}
venv=${SB3_VENV:-target/sb3-venv}
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --upgrade pip
fi
"$venv/bin/pip" install --quiet --progress-bar off \
    torch==2.16.0 stable-baselines3==2.9.2 gymnasium==1.4.0 minigrid==3.2.0 numpy==2.4.6
# one thread: frugal on a shared machine, and the same float reductions every run
OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 CUDA_VISIBLE_DEVICES= \
    "$venv/bin/python" scripts/sb3_fixtures.py "$out"
ls -l "$out"
