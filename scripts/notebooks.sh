#!/usr/bin/env bash
# Set up .venv with the notebooks extra (pinned by requirements.lock) and open the notebooks in
# JupyterLab. Extra arguments go to `jupyter lab` (e.g. --no-browser --port 8899).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh notebooks
exec "${PRS_VENV:-.venv}/bin/jupyter" lab notebooks/ "$@"
