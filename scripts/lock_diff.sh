#!/usr/bin/env bash
# Print the packages whose installed version in VENV differs from requirements.lock.
# (setuptools and wheel are left out on both sides: the lock does not pin them.)
set -uo pipefail
cd "$(dirname "$0")/.."
"$1/bin/python" -m pip freeze --all --exclude-editable 2>/dev/null | grep -v "^prs[-_]jax" \
  | grep -v "^setuptools=\|^wheel=" | LC_ALL=C sort -f > "$1/.freeze"
diffs="$(grep -v '^#' requirements.lock | LC_ALL=C sort -f | diff - "$1/.freeze" | grep '^[<>]' \
  | sed 's/^</  lock:  /; s/^>/  latest:/')"
if [ -n "$diffs" ]; then echo "$diffs"; else echo "  (identical to requirements.lock)"; fi
