"""Headless Chromium for the tests that look at a page as a user's browser does (the Snakemake
report, the MLflow UI): Debian's chromium, installed by setup.sh; the flags keep it off the network
(this machine has none), off the GPU and out of the sandbox (root in a container)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

QUIET_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium(args: list[str], tmp: Path, timeout: int = 120) -> subprocess.CompletedProcess:
    """Run headless Chromium with ``args`` (after the quiet flags) and a fresh profile under ``tmp``."""
    profile = tmp / "chromium-profile"
    profile.mkdir(parents=True, exist_ok=True)
    cmd = [CHROMIUM, *QUIET_FLAGS, f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
