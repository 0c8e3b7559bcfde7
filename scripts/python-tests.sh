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
  if ! python3 -m venv "$venv" 2>/dev/null; then
    # Debian's python3 comes without venv/ensurepip: install it where we may (CI runs as root).
    rm -rf "$venv"
    if command -v apt-get >/dev/null && [[ $(id -u) == 0 ]]; then
      apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
      python3 -m venv "$venv"
    else
      echo "python3 cannot make a venv: install python3-venv (Debian: apt-get install python3-venv)" >&2
      exit 2
    fi
  fi
fi
"$venv/bin/pip" install -q --disable-pip-version-check "maturin>=1.5,<2" numpy "gymnasium>=1.0" pytest "minigrid==3.2.0"
(cd python && VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" CARGO_TARGET_DIR="$PWD/../target/py" maturin develop --release --quiet)
"$venv/bin/python" -m pytest -q python/tests
