#!/usr/bin/env bash
# Fresh machine -> the main job: install, then run `prs demo` on the embedded default.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/prs demo --out "${1:-demo_out}"
