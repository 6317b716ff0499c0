#!/usr/bin/env bash
# Fresh machine -> the test suite: install with the test extra, run the default (not slow) tests.
# pytest's exit code 5 ("no tests collected") is turned into a failure: an empty run must not pass.
set -uo pipefail
cd "$(dirname "$0")/.."
setup_start=$(date +%s)
bash scripts/setup.sh test || exit 1
echo "setup took $(( $(date +%s) - setup_start )) s"
start=$(date +%s)
.venv/bin/python -m pytest -q -n 2 -m "not slow" "$@"
rc=$?
echo "test run took $(( $(date +%s) - start )) s"
if [ "$rc" -eq 5 ]; then
  echo "pytest collected no tests: failing" >&2
  exit 1
fi
exit "$rc"
