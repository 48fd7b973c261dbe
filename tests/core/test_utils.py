"""core.utils helpers that the benchmarks rely on."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from ultrasodm.core.utils import peak_rss_mb


def test_peak_rss_of_a_child_is_its_own_not_its_forking_parents():
    # The parent holds ~400 MB; a benchmark child it starts must not report that as its own peak
    # (Linux carries ru_maxrss over fork + exec; VmHWM starts afresh).
    ballast = np.ones(50_000_000)  # 400 MB, touched
    assert peak_rss_mb() > 350
    child = subprocess.run(
        [sys.executable, "-c", "from ultrasodm.core.utils import peak_rss_mb; print(peak_rss_mb())"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert 0 < float(child.stdout) < 200, child.stdout
    del ballast
