#!/usr/bin/env bash
# Set up (scripts/setup.sh) and run the demo: `handover up` with its embedded router.
# Extra arguments go to `handover up` (try --duration 60, --seed 3, --headless).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/handover up "$@"
