#!/usr/bin/env bash
# Make sure systemd-analyze and systemd-sysusers are on this machine, for the unit-file test
# (tests/test_systemd_unit.py). They come with Debian's systemd package; install it with apt-get
# only when they are missing (nothing is started: the tests only read unit files).
set -euo pipefail

if command -v systemd-analyze >/dev/null && command -v systemd-sysusers >/dev/null; then
    exit 0
fi
if [[ "$(id -u)" != 0 ]]; then
    echo "ensure_systemd_analyze: systemd-analyze is missing and this is not root; run: sudo apt-get install systemd" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends systemd >/dev/null
systemd-analyze --version | head -n 1
