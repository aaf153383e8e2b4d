#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite: ruff, then pytest.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export EDGEAGENT_TEST_DEBS="chromium"
# The pointmap-server tests run a real Triton server from its own venv (scripts/setup.sh).
export EDGEAGENT_TRITON_VENV=1
source scripts/setup.sh
.venv/bin/ruff check edgeagent tests models scripts
exec .venv/bin/python -m pytest "$@"
