#!/usr/bin/env bash
# Make sure Debian's Chromium is installed at /usr/bin/chromium, for the web-viewer test
# (tests/test_web_viewer.py). Installs it with apt-get only when it is missing; does nothing
# otherwise. Needs root (the machines and CI of this project run as root).
set -euo pipefail

if [[ -x /usr/bin/chromium ]]; then
    exit 0
fi
if [[ "$(id -u)" != 0 ]]; then
    echo "ensure_chromium: /usr/bin/chromium is missing and this is not root; run: sudo apt-get install chromium" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends chromium fonts-liberation >/dev/null
/usr/bin/chromium --version
