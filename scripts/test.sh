#!/usr/bin/env bash
# Fresh machine -> the test suite: install with the test extra (pinned by requirements.lock),
# then run the default (not slow) tests on 2 workers.  Extra arguments go to pytest.
#   PRS_VENV=DIR  the virtualenv folder (default .venv); .ci/run passes a fresh one.
# pytest's exit code 5 ("no tests collected") is turned into a failure: an empty run must not pass.
set -uo pipefail
cd "$(dirname "$0")/.."
VENV="${PRS_VENV:-.venv}"
setup_start=$(date +%s)
bash scripts/setup.sh test || exit 1
echo "setup took $(( $(date +%s) - setup_start )) s"
start=$(date +%s)
"$VENV/bin/python" -m pytest -q -n 2 -m "not slow" -p no:cacheprovider "$@"
rc=$?
echo "test run took $(( $(date +%s) - start )) s"
if [ "$rc" -eq 5 ]; then
  echo "pytest collected no tests: failing" >&2
  exit 1
fi
exit "$rc"
