#!/usr/bin/env bash
# A virtual X display for the `chat --preview` window test (Tk on Xvfb).
# Quick and idempotent: does nothing when Xvfb is already there.
set -euo pipefail
command -v Xvfb >/dev/null && exit 0
SUDO=""
if [ "$(id -u)" != "0" ]; then
  command -v sudo >/dev/null 2>&1 || { echo "xvfb.sh: need root (or sudo) to install xvfb" >&2; exit 1; }
  SUDO="sudo -n"
fi
echo "xvfb.sh: installing xvfb with apt-get" >&2
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get -o DPkg::Lock::Timeout=600 update -qq
$SUDO apt-get -o DPkg::Lock::Timeout=600 install -y -qq xvfb >/dev/null
