"""One measurement in a fresh Python process, so that its peak resident set size
(``core.utils.peak_rss_mb``: VmHWM, reset at exec) is that of the measurement alone, imports
included: the harness of the benchmarks of ``bench.metrics`` and ``bench.submission``. The child is
``python -m <module> --child ...``, limited to ``threads`` BLAS threads, and prints its result as
its last line of JSON."""

from __future__ import annotations

import json
import os
import subprocess
import sys

BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def run_child(module: str, *args: str, threads: int = 1) -> dict:
    """Run ``python -m module --child *args`` and return the JSON of its last output line."""
    env = {**os.environ, **{var: str(int(threads)) for var in BLAS_THREAD_VARS}}  # read when numpy loads
    child = subprocess.run(
        [sys.executable, "-m", module, "--child", *args], env=env, capture_output=True, text=True, check=False
    )
    if child.returncode != 0:
        raise RuntimeError(f"benchmark subprocess {module} {args[0] if args else ''} failed:\n{child.stderr.strip()}")
    return json.loads(child.stdout.strip().splitlines()[-1])
