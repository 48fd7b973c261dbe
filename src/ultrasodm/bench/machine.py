"""A machine-speed reference measured in the same run as the runtime table, so that a reader on
another machine can scale the run's figures: fixed single-thread workloads, timed.

- ``python_loop_s``: a pure-Python loop (the interpreter: start-up, DAG, small jobs);
- ``numpy_matmul_s``: float64 matrix products (BLAS, one thread);
- ``torch_conv_s``: a small convolution network's forward and backward pass (what training does);
- ``import_torch_s``: one fresh ``python -c "import torch"`` (every job's start-up; file cache warm).

Each of the first three is the median of ``repeats`` timed runs after one warm-up run. Numbers are seconds: a machine
twice as fast shows half of each. The work is fixed (seeded inputs, fixed sizes), never a time budget.
"""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import sys
import time
from typing import Callable

import numpy as np

from ultrasodm.core.utils import set_threads, write_json

MATMUL_N, MATMUL_COUNT = 384, 8
CONV_SHAPE = (8, 1, 64, 80)  # batch, channels, H, W: the default model resolution
CONV_PASSES = 4
PY_LOOP_N = 1_000_000


def _median_s(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up: allocator, BLAS / oneDNN kernel selection
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(statistics.median(times))


def _python_loop() -> int:
    total = 0
    for i in range(PY_LOOP_N):
        total += i * i % 7
    return total


def _numpy_workload(seed: int) -> Callable[[], object]:
    a = np.random.default_rng(seed).standard_normal((MATMUL_N, MATMUL_N))

    def run():
        b = a
        for _ in range(MATMUL_COUNT):
            b = a @ b
            b /= np.abs(b).max()
        return b

    return run


def _torch_workload(seed: int) -> Callable[[], object]:
    # here, not at the top: torch loads only for the callers that need it
    import torch
    from torch import nn

    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Conv2d(1, 16, 3, padding=1), nn.ReLU(), nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU())
    x = torch.randn(CONV_SHAPE, generator=gen)

    def run():
        for _ in range(CONV_PASSES):
            net.zero_grad()
            net(x).square().mean().backward()

    return run


def _import_torch_s() -> float:
    """One fresh import, no warm-up run: the jobs before this one have warmed the file cache, as
    they have for every job of the run."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import torch"], check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return time.perf_counter() - start


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def measure_machine_speed(out_json=None, repeats: int = 3, seed: int = 0) -> dict:
    """Time the four workloads on one thread; write ``out_json`` (when given); return the record."""
    # here, not at the top: torch loads only for the callers that need it
    import torch

    set_threads(1)
    record = {
        "python_loop_s": _median_s(_python_loop, repeats),
        "numpy_matmul_s": _median_s(_numpy_workload(seed), repeats),
        "torch_conv_s": _median_s(_torch_workload(seed), repeats),
        "import_torch_s": _import_torch_s(),
        "threads": 1,
        "repeats": int(repeats),
        "workloads": {
            "python_loop": f"sum of i*i % 7 for i < {PY_LOOP_N}",
            "numpy_matmul": f"{MATMUL_COUNT} float64 products of {MATMUL_N} x {MATMUL_N} matrices",
            "torch_conv": f"{CONV_PASSES} forward + backward passes of a 2-layer conv net, input {list(CONV_SHAPE)}",
            "import_torch": "python -c 'import torch' in a new process",
        },
        "machine": {
            "cpu": _cpu_model(),
            "logical_cpus": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "torch": torch.__version__,
        },
    }
    if out_json is not None:
        write_json(out_json, record)
    return record


def speed_line(record: dict) -> str:
    """One line for the runtime table: the four reference times of this run."""
    return (
        f"machine-speed reference (this run, one thread, {record['machine']['cpu']}): "
        f"Python loop {record['python_loop_s']:.3f} s, numpy matmul {record['numpy_matmul_s']:.3f} s, "
        f"torch conv fwd+bwd {record['torch_conv_s']:.3f} s, `import torch` {record['import_torch_s']:.2f} s "
        "(a machine twice as fast shows half of each: scale the times above by the ratio)"
    )
