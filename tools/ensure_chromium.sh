#!/bin/sh
# Make sure the system's chromium is installed for the Rerun web-viewer test
# (tests/integration/test_rerun_web.py drives it with Playwright; no browser is downloaded).
# Installs it with apt when running as root on a machine with apt-get; otherwise says why
# not and exits 0 (the test then skips with a clear reason).
set -e
if command -v chromium >/dev/null 2>&1; then
    exit 0
fi
if [ "$(id -u)" != "0" ]; then
    echo "ensure_chromium: chromium is missing and this is not root: the web-viewer test will skip" >&2
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "ensure_chromium: chromium is missing and apt-get is not available: the web-viewer test will skip" >&2
    exit 0
fi
echo "ensure_chromium: installing chromium with apt-get" >&2
if ! { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; }; then
    echo "ensure_chromium: apt-get could not install chromium: the web-viewer test will skip" >&2
fi
exit 0
