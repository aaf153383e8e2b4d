#!/usr/bin/env bash
# Set up (idempotent) and run the demo on the embedded synthetic site.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# torch is only for the export parity tests: the demo does not need it.
EDGEAGENT_SKIP_TORCH="${EDGEAGENT_SKIP_TORCH:-1}" source scripts/setup.sh
exec .venv/bin/edgeagent demo "$@"
