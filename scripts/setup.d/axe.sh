#!/usr/bin/env bash
# axe-core (the accessibility rules engine) for the browser tests' WCAG 2.1 AA check
# (tests/test_web_browser.py injects node_modules/axe-core/axe.min.js into the page).
# Installed from npm into .cache/npm/ (ignored by git), never into the repository's tree.
# Quick and idempotent: does nothing when the pinned version is already there.
set -euo pipefail
cd "$(dirname "$0")/../.."
AXE_VERSION=4.11.1
DEST=.cache/npm
if [ -f "$DEST/node_modules/axe-core/axe.min.js" ] && \
   grep -q "\"version\": \"$AXE_VERSION\"" "$DEST/node_modules/axe-core/package.json" 2>/dev/null; then
  exit 0
fi
command -v npm >/dev/null 2>&1 || { echo "axe.sh: needs npm (the Debian package npm) for axe-core" >&2; exit 1; }
mkdir -p "$DEST"
echo "axe.sh: installing axe-core $AXE_VERSION from npm into $DEST (not system-wide)" >&2
npm install --prefix "$DEST" --no-save --no-audit --no-fund --silent "axe-core@$AXE_VERSION"
