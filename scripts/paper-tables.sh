#!/usr/bin/env bash
# The paper's comparison (Tables 2 and 3): all eight methods, seeds 0-4, 2,000 expert-involved
# steps, the paper's hyperparameters, on MiniGrid-MultiRoom-N6-S6-v0 and MetaDrive-Safe-v0
# (trained on the training maps, evaluated on the 50 test maps).
# Usage: scripts/paper-tables.sh [OUT_DIR] [minigrid|metadrive|both] [neural|privileged]
#   neural (default): the simulated human is a neural expert trained here on the agent's own
#     observation (MiniGrid: `neural-paper`, 0.79 alone, like the paper's 0.78; MetaDrive:
#     `neural`), as in the paper;
#   privileged: the optimal BFS expert (MiniGrid) and the privileged planner (MetaDrive), which
#     read the true state.
# Finished runs are skipped and interrupted ones resumed: rerun the same command after a stop.
# Each sweep ends with its figures (`aim report`): OUT/SETTING/ENV/report/report.html.
set -euo pipefail
out=${1:-runs/paper}
which=${2:-both}
setting=${3:-neural}
aim=${AIM:-target/release/aim}
methods=aim,bc,hg-dagger,pvp,ensemble-dagger,thrifty-dagger,aim-no-td,aim-reward
case $setting in
  neural) mg_expert=neural-paper; md_expert=neural ;;
  privileged) mg_expert=bfs; md_expert=planner ;;
  *) echo "unknown setting \`$setting\`: expected neural or privileged" >&2; exit 2 ;;
esac
# A sweep with a failed run exits 1: its report is still written (listing the run), then the
# script exits with the sweep's status.
rc=0
cfg_dir=$(mktemp -d)
trap 'rm -rf "$cfg_dir"' EXIT
if [[ $which == minigrid || $which == both ]]; then
  echo "expert = \"$mg_expert\"" > "$cfg_dir/minigrid.toml"
  "$aim" sweep --env MiniGrid-MultiRoom-N6-S6-v0 --methods "$methods" --seeds 0-4 --budget 2000 --config "$cfg_dir/minigrid.toml" --out "$out/$setting/minigrid" || rc=$?
  "$aim" report "$out/$setting/minigrid" --out "$out/$setting/minigrid/report"
fi
if [[ $which == metadrive || $which == both ]]; then
  echo "expert = \"$md_expert\"" > "$cfg_dir/metadrive.toml"
  "$aim" sweep --env MetaDrive-Safe-v0 --methods "$methods" --seeds 0-4 --budget 2000 --config "$cfg_dir/metadrive.toml" --out "$out/$setting/metadrive" || rc=$?
  "$aim" report "$out/$setting/metadrive" --out "$out/$setting/metadrive/report"
fi
exit $rc
