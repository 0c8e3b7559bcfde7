#!/usr/bin/env bash
# The MiniGrid comparison of issue 3: AIM, BC and HG-DAgger on MiniGrid-MultiRoom-N6-S6-v0 with
# the paper's four actions and hyperparameters, 2,000 expert-involved steps, seeds 0-4.
# Usage: scripts/minigrid-table3.sh [OUT_DIR]   (finished runs are skipped, interrupted ones resumed)
set -euo pipefail
out=${1:-runs/minigrid-table3}
aim=${AIM:-target/release/aim}
"$aim" sweep --env MiniGrid-MultiRoom-N6-S6-v0 --methods aim,bc,hg-dagger --seeds 0-4 --budget 2000 --out "$out"
