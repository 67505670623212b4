#!/usr/bin/env bash
# The system packages the tests need beyond what pip installs: Chromium, for the dashboard's
# browser tests (tests/test_dashboard.py, and the launch test that checks its report in it).
# Installs what is missing with apt-get (as root, else through sudo); does nothing when all is
# there. The README's test command and .ci/run both start with it.
set -euo pipefail

if command -v chromium >/dev/null 2>&1; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "Chromium is missing and there is no apt-get here: install Chromium (a 'chromium' on PATH) by hand" >&2
  exit 1
fi
sudo=""
if [ "$(id -u)" -ne 0 ]; then
  sudo="sudo"
fi
echo "installing chromium with apt-get (about 2 minutes) ..." >&2
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq chromium >/dev/null
command -v chromium >/dev/null
