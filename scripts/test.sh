#!/usr/bin/env bash
# Install icedrift with its test extras into .venv and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
# skipped when .venv already holds this install (scripts/install.sh)
source scripts/install.sh "test,distributed"
# The map page's browser test drives Debian's chromium (Playwright downloads no browser).
# Installed once when missing and running as root; the test skips, saying why, without it.
if [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get -y -q install chromium; } >/dev/null 2>&1 \
        || echo "scripts/test.sh: could not install chromium; the browser test will be skipped" >&2
fi
exec .venv/bin/python -m pytest -q "$@"
