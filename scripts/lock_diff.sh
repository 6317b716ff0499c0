#!/usr/bin/env bash
# Print the packages whose installed version in VENV differs from requirements.lock.
set -uo pipefail
cd "$(dirname "$0")/.."
"$1/bin/python" -m pip freeze --all --exclude-editable 2>/dev/null | grep -v "^prs[-_]jax" | LC_ALL=C sort -f > "$1/.freeze"
grep -v '^#' requirements.lock | LC_ALL=C sort -f | diff - "$1/.freeze" | grep '^[<>]' \
  | sed 's/^</  lock:  /; s/^>/  latest:/' || echo "  (identical to requirements.lock)"
