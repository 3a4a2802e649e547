#!/usr/bin/env bash
# A virtual X display for the `chat --preview` window test (Tk on Xvfb).
set -euo pipefail
command -v Xvfb >/dev/null && exit 0
export DEBIAN_FRONTEND=noninteractive
apt-get -o DPkg::Lock::Timeout=600 update -qq
apt-get -o DPkg::Lock::Timeout=600 install -y -qq xvfb >/dev/null
