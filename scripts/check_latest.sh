#!/usr/bin/env bash
# Install the NEWEST versions pyproject.toml allows into a throw-away virtualenv (no lock) and
# run the fast tests there: what a user who installs prs_jax into their own environment gets.
# Run it before every submission. If it fails, fix the code or cap the range in pyproject.toml.
#
# Usage: bash scripts/check_latest.sh [--write-lock] [pytest args...]
#   --write-lock  when the tests pass, write that environment to requirements.lock (the
#                 deliberate lock refresh; review and commit the diff).
set -uo pipefail
cd "$(dirname "$0")/.."
write_lock=0
if [ "${1:-}" = "--write-lock" ]; then write_lock=1; shift; fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
export PRS_VENV="$tmp/venv"
start=$(date +%s)
PRS_NO_LOCK=1 bash scripts/setup.sh test || { echo "check_latest: install failed" >&2; exit 1; }
echo "latest-versions install took $(( $(date +%s) - start )) s"
bash scripts/lock_diff.sh "$PRS_VENV" || true
"$PRS_VENV/bin/python" -m pytest -q -n 2 -m "not slow" -p no:cacheprovider "$@"
rc=$?
if [ "$rc" -eq 5 ]; then echo "check_latest: no tests collected" >&2; exit 1; fi
if [ "$rc" -ne 0 ]; then echo "check_latest: FAILED with the newest allowed versions" >&2; exit "$rc"; fi
if [ "$write_lock" = "1" ]; then
  bash scripts/write_lock.sh "$PRS_VENV"
fi
echo "check_latest: passed with the newest allowed versions"
