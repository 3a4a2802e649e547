#!/usr/bin/env bash
# The README's test command: install fastvg with its test tools, the system packages some
# suites need (scripts/setup.d/*.sh: browser, ROS), run the static checks (scripts/lint.sh:
# ruff, mypy, import layers; FASTVG_LINT=strict|warn|off), then run pytest (slow suites excluded
# unless FASTVG_SLOW=1). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --test
for step in scripts/setup.d/*.sh; do
  [ -e "$step" ] || continue
  bash "$step" || echo "setup step $step failed; the tests that need it will say why they are skipped" >&2
done
bash scripts/lint.sh
export FASTVG_PROGRESS=0
if [ "${FASTVG_SLOW:-0}" = "1" ]; then
  exec .venv/bin/python -m pytest "$@"
fi
exec .venv/bin/python -m pytest -m "not slow" "$@"
