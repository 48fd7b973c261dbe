#!/usr/bin/env bash
# Installs everything the workflow and its tests need on a fresh machine with Python 3.11 and pip:
# the package (editable) with its pinned dependencies, and, for the report test, Debian's headless
# Chromium when it is missing and we may install system packages.
set -euo pipefail
cd "$(dirname "$0")"
python3 -m pip install --quiet --disable-pip-version-check -e '.[dev]'
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
      || echo "setup.sh: could not install chromium; the report rendering test will be skipped" >&2
  else
    echo "setup.sh: chromium not found (install Debian's 'chromium' for the report rendering test)" >&2
  fi
fi
