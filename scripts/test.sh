#!/usr/bin/env bash
# The README's test command: install fastvg with its test tools, the system packages some
# suites need (scripts/setup.d/*.sh: browser, ROS), run the static checks (scripts/lint.sh:
# ruff, mypy, import layers; FASTVG_LINT=strict|warn|off), then run pytest (slow suites excluded
# unless FASTVG_SLOW=1). Extra arguments go to pytest. The system packages are installed
# system-wide with apt-get (root or sudo) when missing; FASTVG_SYSTEM_PACKAGES=0 skips them
# (their suites are then skipped with the reason).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --test
if [ "${FASTVG_SYSTEM_PACKAGES:-1}" = "0" ]; then
  echo "test.sh: FASTVG_SYSTEM_PACKAGES=0: not installing system packages; suites that need them are skipped" >&2
else
  echo "test.sh: installing missing system packages system-wide with apt-get (scripts/setup.d: Chromium, ROS 1," \
       "Xvfb; axe-core from npm into .cache/npm); FASTVG_SYSTEM_PACKAGES=0 skips this" >&2
  for step in scripts/setup.d/*.sh; do
    [ -e "$step" ] || continue
    bash "$step" || echo "setup step $step failed; the tests that need it will say why they are skipped" >&2
  done
fi
bash scripts/lint.sh
export FASTVG_PROGRESS=0
if [ "${FASTVG_SLOW:-0}" = "1" ]; then
  exec .venv/bin/python -m pytest "$@"
fi
exec .venv/bin/python -m pytest -m "not slow" "$@"
