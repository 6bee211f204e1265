#!/usr/bin/env bash
# One-time set-up of a fresh Debian/Ubuntu machine (idempotent; fast when already done):
# system packages (gcc for the firmware codec test, Chromium for the browser tests, curl for
# the documents' examples), the Python package with its dev extra, and the dashboard's npm
# packages.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
command -v gcc >/dev/null 2>&1 || need_apt+=(gcc)
command -v g++ >/dev/null 2>&1 || need_apt+=(g++)
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium chromium-driver)
command -v npm >/dev/null 2>&1 || need_apt+=(nodejs npm)
command -v curl >/dev/null 2>&1 || need_apt+=(curl)  # the documents' examples (tests)
if [ ${#need_apt[@]} -gt 0 ]; then
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    echo "setup: installing ${need_apt[*]} with apt-get" >&2
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "${need_apt[@]}"
fi

python3 -m pip install -q --disable-pip-version-check -e ".[dev]"

if [ -f web/package.json ]; then
    (cd web && npm install --no-audit --no-fund --loglevel=error)
fi
echo "setup: done" >&2
