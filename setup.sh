#!/usr/bin/env bash
# Installs everything the workflow and its tests need on a fresh machine with Python 3.11 and pip:
# the package (editable) with its pinned dependencies, and, for the report test, Debian's headless
# Chromium when it is missing and we may install system packages, and, for the local SLURM test
# (tests/cluster/), Debian's slurm-wlm and munge the same way.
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
if ! command -v sbatch >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null) \
      || echo "setup.sh: could not install slurm-wlm and munge; the local SLURM test will be skipped" >&2
  else
    echo "setup.sh: sbatch not found (the local SLURM test needs root and Debian's 'slurm-wlm' and 'munge'); it will be skipped" >&2
  fi
fi
