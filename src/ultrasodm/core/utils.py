"""Small helpers shared by every stage: atomic writes, thread limits, seeding, config hashing."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import random
import resource
import sys
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from ultrasodm.core.errors import ConfigError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    A job killed half-way therefore never leaves a truncated output that a later run would trust.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files; give the result the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        if tmp_path.is_file():
            os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_json(path: str | os.PathLike, obj) -> None:
    """Write JSON atomically (sorted keys, so identical content gives identical bytes)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def set_threads(n: int) -> None:
    """Limit torch and OpenCV to ``n`` threads (the rule's ``threads``).

    Libraries not imported yet are not imported here (a torch import costs ~2 s, and a job that
    never uses torch should not pay it): they read ``OMP_NUM_THREADS`` when they load."""
    n = max(1, int(n))
    os.environ["OMP_NUM_THREADS"] = str(n)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(n)
        with contextlib.suppress(RuntimeError):  # may only be set once per process
            torch.set_num_interop_threads(1)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        cv2.setNumThreads(n)


def seed_everything(seed: int) -> None:
    """Seed Python, numpy and torch (CPU and CUDA) from one integer."""
    random.seed(seed)
    np.random.seed(seed % (2**32))
    try:
        # here, not at the top: torch loads only for the callers that need it
        import torch

        torch.manual_seed(seed)
    except ImportError:  # pragma: no cover
        pass


def config_hash(cfg: dict, length: int = 12) -> str:
    """A short stable hash of a config dict (key order does not matter)."""
    blob = json.dumps(cfg, sort_keys=True, default=_json_default).encode()
    return hashlib.sha256(blob).hexdigest()[:length]


def resolve_device(name: str):
    """Config ``device`` (cpu | cuda | auto: CUDA when available) -> ``torch.device``."""
    # here, not at the top: torch loads only for the callers that need it
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: cuda requested but torch sees no CUDA device")
    return torch.device(name)


def peak_rss_mb() -> float:
    """This process's peak resident set size in MB: ``VmHWM`` of /proc/self/status, which exec
    resets, so a benchmark child measures itself alone. ``ru_maxrss`` is not enough on Linux: a
    child forked from a 2 GB process (a test run, Snakemake) and exec'ed reports the parent's 2 GB
    as its own peak. Off Linux, ``ru_maxrss`` (kB on Linux, bytes on macOS)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0
