#!/usr/bin/env bash
# Debian chromium (and its driver) for the browser tests (tests/test_web_browser.py).
# Quick and idempotent: does nothing when /usr/bin/chromium is already there.
set -euo pipefail
if [ -x /usr/bin/chromium ]; then
  exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
  command -v sudo >/dev/null 2>&1 || { echo "chromium.sh: need root (or sudo) to install chromium" >&2; exit 1; }
  SUDO="sudo -n"
fi
echo "chromium.sh: installing chromium and chromium-driver with apt-get" >&2
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get -o DPkg::Lock::Timeout=600 update -q
$SUDO apt-get -o DPkg::Lock::Timeout=600 install -y -q chromium chromium-driver
