#!/usr/bin/env bash
# Write requirements.lock from a tested virtualenv: every installed distribution, pinned, except
# prs_jax itself.  Usage: bash scripts/write_lock.sh VENV
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$1"
py="$("$venv/bin/python" -c 'import platform,sys; print(f"{sys.version.split()[0]} {platform.system()} {platform.machine()}")')"
{
  echo "# The tested environment of prs_jax: Python $py, all extras that scripts/setup.sh installs."
  echo "# Used as pip constraints by scripts/setup.sh. Refresh deliberately with"
  echo "#   bash scripts/check_latest.sh --write-lock"
  echo "# (newest allowed versions, fast tests must pass), then review and commit the diff."
  echo "# Written $(date -u +%Y-%m-%d)."
  "$venv/bin/python" -m pip freeze --all --exclude-editable 2>/dev/null \
    | grep -v "^prs[-_]jax" | grep -v "^setuptools=\|^wheel=" | LC_ALL=C sort -f
} > requirements.lock.tmp
mv requirements.lock.tmp requirements.lock
echo "wrote requirements.lock ($(grep -vc '^#' requirements.lock) pins)"
