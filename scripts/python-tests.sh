#!/usr/bin/env bash
# Builds the Python package (python/, PyO3 + maturin) into a fresh virtual environment and runs
# its pytest suite: Gymnasium's env checker on every id, the vector env, the experts, bad input,
# and step-for-step conformance with the `minigrid` package (installed from PyPI).
# Usage: scripts/python-tests.sh [VENV_DIR]   (default target/py-venv; reused when it exists)
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v python3 >/dev/null; then
  echo "python3 is needed for the Python tests (Debian: apt-get install python3 python3-venv)" >&2
  exit 2
fi
mkdir -p target
venv=$(python3 -c 'import os, sys; print(os.path.abspath(sys.argv[1]))' "${1:-target/py-venv}")
if [[ ! -x $venv/bin/python ]]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install -q --disable-pip-version-check "maturin>=1.5,<2" numpy "gymnasium>=1.0" pytest "minigrid==3.2.0"
(cd python && VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" CARGO_TARGET_DIR="$PWD/../target/py" maturin develop --release --quiet)
"$venv/bin/python" -m pytest -q python/tests
