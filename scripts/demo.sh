#!/usr/bin/env bash
# Set up (idempotent) and run the demo on the embedded synthetic site.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/setup.sh
exec .venv/bin/edgeagent demo "$@"
