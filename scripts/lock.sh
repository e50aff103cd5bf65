#!/usr/bin/env bash
# Re-resolve the lock (constraints.txt) from pyproject.toml in a fresh virtual environment:
# the newest versions the index serves that fit pyproject's ranges, for the project and its
# test and cluster extras. Review the diff, run the tests, commit both files together.
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"${PYTHON:-python3}" -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install -q --upgrade pip
"$tmp/venv/bin/python" -m pip install -q '.[test,cluster]'
{
  echo "# The lock: every package the project, its test extra and its cluster extra resolve to, pinned."
  echo "# scripts/setup.sh, CI (.ci/run via scripts/test.sh) and the Dockerfile install with -c constraints.txt."
  echo "# Regenerate after changing pyproject.toml: bash scripts/lock.sh"
  "$tmp/venv/bin/python" -m pip freeze --exclude-editable | grep -v '^youbot-handover'
} > constraints.txt
echo "lock: constraints.txt written ($(grep -vc '^#' constraints.txt) packages)"
