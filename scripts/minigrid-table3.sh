#!/usr/bin/env bash
# The MiniGrid comparison of issue 3: AIM, BC and HG-DAgger on MiniGrid-MultiRoom-N6-S6-v0 with
# the paper's four actions and hyperparameters, 2,000 expert-involved steps, seeds 0-4.
# Usage: scripts/minigrid-table3.sh [OUT_DIR]   (runs already finished are skipped)
set -euo pipefail
out=${1:-runs/minigrid-table3}
aim=${AIM:-target/release/aim}
mkdir -p "$out"
for method in bc hg-dagger aim; do
  for seed in 0 1 2 3 4; do
    dir="$out/${method}__MiniGrid-MultiRoom-N6-S6-v0__${seed}"
    if [ -f "$dir/summary.json" ]; then continue; fi
    if [ -f "$dir/config.toml" ]; then
      "$aim" train --resume "$dir" --json > "$dir.json"
    else
      "$aim" train --env MiniGrid-MultiRoom-N6-S6-v0 --method "$method" --seed "$seed" --budget 2000 --out "$dir" --json > "$dir.json"
    fi
  done
done
