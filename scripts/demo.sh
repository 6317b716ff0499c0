#!/usr/bin/env bash
# Fresh machine -> the main job: install (pinned by requirements.lock), then `prs demo` on the
# embedded default (shipped priors, a generated test shape).  Usage: bash scripts/demo.sh [OUTDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${PRS_VENV:-.venv}"
start=$(date +%s)
bash scripts/setup.sh
echo "setup took $(( $(date +%s) - start )) s"
exec "$VENV/bin/prs" demo --out "${1:-demo_out}"
