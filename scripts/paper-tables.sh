#!/usr/bin/env bash
# The paper's comparison (Tables 2 and 3): all eight methods, seeds 0-4, 2,000 expert-involved
# steps, the paper's hyperparameters, on MiniGrid-MultiRoom-N6-S6-v0 and MetaDrive-Safe-v0
# (trained on the training maps, evaluated on the 50 test maps, the planner as the human).
# Usage: scripts/paper-tables.sh [OUT_DIR] [minigrid|metadrive|both]
# Finished runs are skipped and interrupted ones resumed: rerun the same command after a stop.
set -euo pipefail
out=${1:-runs/paper}
which=${2:-both}
aim=${AIM:-target/release/aim}
methods=aim,bc,hg-dagger,pvp,ensemble-dagger,thrifty-dagger,aim-no-td,aim-reward
if [[ $which == minigrid || $which == both ]]; then
  "$aim" sweep --env MiniGrid-MultiRoom-N6-S6-v0 --methods "$methods" --seeds 0-4 --budget 2000 --out "$out/minigrid"
fi
if [[ $which == metadrive || $which == both ]]; then
  "$aim" sweep --env MetaDrive-Safe-v0 --methods "$methods" --seeds 0-4 --budget 2000 --out "$out/metadrive"
fi
