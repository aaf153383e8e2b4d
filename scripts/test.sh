#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite: ruff, then pytest.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export EDGEAGENT_TEST_DEBS="chromium"
# The pointmap-server tests run a real Triton server from its own venv (scripts/setup.sh).
export EDGEAGENT_TRITON_VENV=1
source scripts/setup.sh
tmp_free="$(free_gib "${TMPDIR:-/tmp}")"
if [ -n "$tmp_free" ] && awk -v f="$tmp_free" 'BEGIN { exit !(f < 3) }'; then
  echo "test: warning: only $tmp_free GiB free in ${TMPDIR:-/tmp}; the suite writes up to about 3 GiB there" >&2
fi
.venv/bin/ruff check edgeagent tests models scripts
exec .venv/bin/python -m pytest "$@"
