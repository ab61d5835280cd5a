#!/usr/bin/env bash
# Debian packages the tests need: Chromium for the end-to-end browser tests (driven by Playwright's
# Python package with executable_path=/usr/lib/chromium/chromium; never `playwright install`), and
# gcc, which compiles the exported C headers in the tests.
set -euo pipefail
if [ -x /usr/lib/chromium/chromium ] && command -v gcc > /dev/null; then
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
$SUDO apt-get update -q
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q chromium gcc
