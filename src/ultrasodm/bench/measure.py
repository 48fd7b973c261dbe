"""Two measurements every benchmark shares: wall time of a call and the peak tensor memory it needs.

Wall time is the median of repeated calls after warm-up calls (the first call of a shape pays for
allocator growth and oneDNN kernel selection). Peak memory is measured with the PyTorch profiler's
memory events: the running sum of every tensor allocation and free during the call, maximised over
time. This is the CPU counterpart of ``torch.cuda.max_memory_allocated`` (tensors only, beyond what
was already allocated when the call started), so it does not depend on the allocator's caching or on
what the rest of the process holds, unlike the process's resident set size.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile


@dataclass(frozen=True)
class Timing:
    """Seconds per call over ``repeats`` timed calls."""

    median_s: float
    min_s: float
    repeats: int


def time_call(
    fn: Callable[[], object], repeats: int = 3, warmup: int = 1, min_total_s: float = 0.0, max_repeats: int = 50
) -> Timing:
    """Call ``fn`` ``warmup`` times untimed, then at least ``repeats`` times timed, and more (up to
    ``max_repeats``) until the timed calls add up to ``min_total_s``: fast calls get many samples,
    whose minimum is robust to the odd slow one. Returns the median and the minimum."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    for _ in range(warmup):
        fn()
    times: list[float] = []
    while len(times) < repeats or (sum(times) < min_total_s and len(times) < max_repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return Timing(median_s=statistics.median(times), min_s=min(times), repeats=len(times))


def peak_memory_bytes(fn: Callable[[], object]) -> int:
    """Peak bytes of CPU tensor memory allocated during one call of ``fn``, beyond the start level.

    Uses the profiler's per-allocation memory events (``profile_memory=True``). The profiler's
    raw event list is reached through ``prof.profiler.kineto_results``, the same list that
    ``torch.profiler``'s own memory timeline reads; it has no public accessor.
    """
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    try:
        events = prof.profiler.kineto_results.events()
    except AttributeError as exc:  # pragma: no cover - only if a torch release renames it
        raise RuntimeError(f"this torch ({torch.__version__}) hides the profiler's memory events") from exc
    memory = sorted(
        (e.start_ns(), e.nbytes()) for e in events if e.name() == "[memory]" and str(e.device_type()).endswith("CPU")
    )
    if not memory:
        return 0
    running = np.cumsum([nbytes for _, nbytes in memory])  # bytes held above the start level
    return int(max(0, running.max()))
