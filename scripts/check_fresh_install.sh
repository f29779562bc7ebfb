#!/usr/bin/env bash
# The README's fresh-machine path on a clean clone: `make setup` (new venv, deps from PyPI),
# then `make test` (chromium if missing, ruff, pyright, pytest). Prints how long each took.
# Usage: scripts/check_fresh_install.sh [DIR]   (default: a new temporary directory)
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
dest="${1:-$(mktemp -d /tmp/tsdob-fresh.XXXXXX)}"
rm -rf "$dest"
git clone --quiet "$repo" "$dest"
cd "$dest"
echo "fresh clone of $(git -C "$repo" rev-parse --short HEAD) in $dest"
t0=$(date +%s)
PIP_NO_CACHE_DIR=1 make setup
t1=$(date +%s)
make test
t2=$(date +%s)
echo "make setup: $((t1 - t0)) s   make test: $((t2 - t1)) s   (screenshot: $dest/test-artifacts/browser.png)"
