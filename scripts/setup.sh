#!/usr/bin/env bash
# Set-up on a fresh machine: the package with its test tools, and the browser the live page's
# tests drive (Debian's chromium; Playwright's own browser download is not used).
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -e ".[test]"
if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        export DEBIAN_FRONTEND=noninteractive
        (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) \
            || echo "setup: chromium could not be installed; the browser test will be skipped" >&2
    else
        echo "setup: install chromium (sudo apt-get install chromium) for the browser test" >&2
    fi
fi
