#!/usr/bin/env bash
# The real-mesh scoreboard in one command: every mesh of ../shared/data at 64, 96 and 128
# voxels (seed-0 random rotation, MC33 inputs built by `prs bench`), the peers and the PRS rows
# that the README quotes, scored on 100,000 samples. Writes OUT/summary.md (per-resolution
# means, with the command, the commit and the date) and OUT/results.csv (every case).
#
#   bash experiments/scoreboard.sh [OUT]        # default OUT: experiments/results/scoreboard
#
# About 50 minutes on 2 CPU cores. Run it on a clean checkout so that the summary names a
# commit, not a +dirty one. It resumes: run again after an interrupt, and the rows OUT already
# holds from the same commit are kept (`prs bench --resume`). The meshes are for evaluation
# only: nothing is tuned on them.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-experiments/results/scoreboard}"
data="${PRS_SHARED_DATA:-../shared/data}"
if [ ! -d "$data/abc" ]; then
  echo "scoreboard: no real meshes at $data (expected $data/abc/*.stl and $data/classic/fandisk.obj); set PRS_SHARED_DATA" >&2
  exit 2
fi
prs="${PRS:-.venv/bin/prs}"
"$prs" bench --gt "$data"/abc/*.stl "$data"/classic/fandisk.obj --resolution 64 96 128 \
  --methods MC33 DC EMC GNF NDC PRS "PRS no-collapse" PRS-oracle "PRS-oracle no-collapse" \
  --samples 100000 --no-figures --resume --out "$out"
echo "scoreboard: $out/summary.md"
