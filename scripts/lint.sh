#!/usr/bin/env bash
# The static checks: ruff (lint of src/, format of src/, tests/, benchmarks/), mypy (types of src/) and lint-imports (the import layers and
# "no cycles" contracts in pyproject.toml). scripts/test.sh runs it before the tests.
#
#   bash scripts/lint.sh            # mode from FASTVG_LINT, default below
#   FASTVG_LINT=strict bash scripts/lint.sh   # any finding fails (exit 1)
#   FASTVG_LINT=warn bash scripts/lint.sh     # findings are printed, exit 0
#   FASTVG_LINT=off bash scripts/lint.sh      # skip
#
# Every tool runs even when an earlier one found something, so one run shows everything.
set -uo pipefail
cd "$(dirname "$0")/.."
# strict: CI fails on any finding (FASTVG_LINT=warn prints them and goes on, e.g. while editing)
DEFAULT_MODE=strict
MODE=${FASTVG_LINT:-$DEFAULT_MODE}
case "$MODE" in
  off) exit 0 ;;
  strict|warn) ;;
  *) echo "FASTVG_LINT must be strict, warn or off, got '$MODE'" >&2; exit 2 ;;
esac
BIN=${FASTVG_LINT_BIN:-.venv/bin}
failed=()
run() {  # run NAME CMD...: print a header, run, remember a failure
  local name=$1; shift
  echo "== $name" >&2
  if ! "$@"; then failed+=("$name"); fi
}
run "ruff check" "$BIN/ruff" check src
run "ruff format" "$BIN/ruff" format --check src tests benchmarks
run "mypy" "$BIN/mypy"
run "lint-imports" "$BIN/lint-imports" --no-cache
if [ ${#failed[@]} -eq 0 ]; then
  echo "lint: ruff, mypy and the import contracts pass" >&2
  exit 0
fi
echo "lint: ${failed[*]} found problems (FASTVG_LINT=$MODE)" >&2
[ "$MODE" = strict ] && exit 1
exit 0
