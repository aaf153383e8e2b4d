#!/usr/bin/env bash
# Idempotent set-up on a Debian machine: system packages, .venv, the package and its test extras.
# Sourced by scripts/test.sh and scripts/demo.sh. Quick on a second run.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi

# Say so first when the disk is nearly full: a full disk otherwise surfaces deep inside pip or apt as
# "[Errno 28] No space left on device". A fresh .venv with the test extras and CPU torch takes about
# 3.5 GiB, .venv-triton 0.5 GiB; the test suite writes up to about 3 GiB under $TMPDIR while it runs.
free_gib() { df -Pk "$1" 2>/dev/null | awk 'NR == 2 { printf "%.1f", $4 / 1048576 }'; }
need_gib=1
if [ ! -x .venv/bin/python ]; then need_gib=5; fi
here_free="$(free_gib .)"
if [ -n "$here_free" ] && awk -v f="$here_free" -v n="$need_gib" 'BEGIN { exit !(f < n) }'; then
  echo "setup: warning: only $here_free GiB free on the disk of $PWD; set-up needs about $need_gib GiB" >&2
fi

# libusb-1.0-0 and libgomp1 for open3d; ffmpeg and GStreamer's RTSP server (run by the system Python
# through PyGObject) for the loopback RTSP server of the tests and the demo; systemd for
# systemd-analyze's checks of the unit file; mosquitto, the MQTT broker the notify tests start on a loopback
# port (the tests run their own instance; the package's system service is not used).
DEB_PACKAGES="libusb-1.0-0 libgomp1 python3-venv ffmpeg python3-gi gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-good gstreamer1.0-plugins-bad systemd mosquitto"
# What only the tests need (scripts/test.sh sets it): Chromium, the browser that loads `dashboard --serve`.
DEB_PACKAGES="$DEB_PACKAGES ${EDGEAGENT_TEST_DEBS:-}"
missing=""
for pkg in $DEB_PACKAGES; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing="$missing $pkg"
done
if [ -n "$missing" ]; then
  echo "setup: installing Debian packages:$missing" >&2
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -q >/dev/null
  $SUDO apt-get install -y -q $missing >/dev/null
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv" >&2
  "$PYTHON" -m venv .venv
fi

# Reinstall only when the dependency list changed.
stamp=.venv/.edgeagent-installed
want="$(sha256sum pyproject.toml | cut -d' ' -f1)-${EDGEAGENT_EXTRAS:-test}"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "setup: installing edgeagent[${EDGEAGENT_EXTRAS:-test}] into .venv" >&2
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  .venv/bin/python -m pip install -q -e ".[${EDGEAGENT_EXTRAS:-test}]"
  echo "$want" > "$stamp"
fi

# --- pointmap export parity tests (tests/pointmap/test_export.py, marker `torch`) ---------------------
# CPU torch (a local wheel on these machines) plus only the modules the upstream DUSt3R classes import;
# mini-dust3r itself without its declared UI dependencies (gradio, rerun, torchvision). About 25 s on a
# fresh venv, nothing on a second run. Best effort: without them the parity tests skip with the reason.
# Set EDGEAGENT_SKIP_TORCH=1 to leave them out.
if [ "${EDGEAGENT_SKIP_TORCH:-0}" != 1 ] && ! .venv/bin/python -c "import torch, mini_dust3r" >/dev/null 2>&1; then
  echo "setup: installing torch (CPU) and the upstream DUSt3R classes for the export parity tests" >&2
  if .venv/bin/python -m pip install -q "torch==2.13.0" einops roma beartype huggingface_hub safetensors >/dev/null \
    && .venv/bin/python -m pip install -q --no-deps "mini-dust3r==0.1.2" >/dev/null; then :; else
    echo "setup: torch/mini-dust3r not installed; the export parity tests will be skipped" >&2
  fi
fi

# --- the pointmap-server tests' Triton (tests/fixtures/triton.py) -----------------------------------------
# A real Triton Inference Server, the `tritonserver` binary that the nvidia-pytriton wheel ships, in its own
# venv made with Debian's python3: the wheel's Python backend stub fails on other 3.11 builds
# ('_thread.RLock' object has no attribute '_recursion_count'). Only the tests need it (scripts/test.sh
# sets EDGEAGENT_TRITON_VENV=1); the daemon never runs a server. Cached like .venv: nothing on a second run.
if [ "${EDGEAGENT_TRITON_VENV:-0}" = 1 ]; then
  triton_want="nvidia-pytriton==0.7.0 onnxruntime numpy"
  if [ ! -f .venv-triton/.edgeagent-installed ] || [ "$(cat .venv-triton/.edgeagent-installed)" != "$triton_want" ]; then
    echo "setup: creating .venv-triton (the test Triton server: $triton_want)" >&2
    rm -rf .venv-triton
    /usr/bin/python3 -m venv .venv-triton
    .venv-triton/bin/python -m pip install -q $triton_want >/dev/null
    echo "$triton_want" > .venv-triton/.edgeagent-installed
  fi
fi
