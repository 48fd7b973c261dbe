"""The paper's uncertainty-aware safety gate: three levels from two calibrated thresholds.

    safe      sigma_t^2 <  tau1
    caution   tau1 <= sigma_t^2 < tau2
    critical  sigma_t^2 >= tau2

Safe frames go straight to the reconstruction; caution and critical frames trigger the saliency
maps and the operator prompts (``ultrasodm.hitl.prompts``). The thresholds come from
``ultrasodm.uncertainty.calibration`` and are stored as JSON (``save_thresholds`` / ``load_thresholds``).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import write_json

SAFE, CAUTION, CRITICAL = 0, 1, 2
LEVEL_NAMES = ("safe", "caution", "critical")


@dataclass(frozen=True)
class Thresholds:
    """Gate thresholds on sigma^2 (units of sigma^2: see ``ultrasodm.uncertainty.mc_dropout``).

    ``details`` records how they were chosen (rule, error levels in mm, counts) so the JSON file
    explains itself; it plays no part in the gate.
    """

    tau1: float
    tau2: float
    details: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("tau1", "tau2"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.tau1 > self.tau2:
            raise ValueError(f"tau1 ({self.tau1}) must not exceed tau2 ({self.tau2})")


def gate_levels(sigma2, tau1: float, tau2: float) -> np.ndarray:
    """Level of each frame: (...) sigma^2 -> (...) int8 in {SAFE, CAUTION, CRITICAL}."""
    if tau1 > tau2:
        raise ValueError(f"tau1 ({tau1}) must not exceed tau2 ({tau2})")
    s = np.asarray(sigma2, dtype=np.float64)
    if np.isnan(s).any():
        raise ValueError("sigma2 contains NaN")
    levels = np.full(s.shape, SAFE, dtype=np.int8)
    levels[s >= tau1] = CAUTION
    levels[s >= tau2] = CRITICAL
    return levels


def gate_level(sigma2: float, thresholds: Thresholds) -> int:
    """Level of one frame (the streaming case)."""
    return int(gate_levels(np.float64(sigma2), thresholds.tau1, thresholds.tau2))


def level_shares(levels) -> dict[str, float]:
    """Share of frames at each level, e.g. ``{"safe": 0.8, "caution": 0.15, "critical": 0.05}``."""
    levels = np.asarray(levels)
    n = max(levels.size, 1)
    return {name: float(np.count_nonzero(levels == code)) / n for code, name in enumerate(LEVEL_NAMES)}


def save_thresholds(path: str | os.PathLike, thresholds: Thresholds) -> None:
    write_json(path, asdict(thresholds))


def load_thresholds(path: str | os.PathLike) -> Thresholds:
    """Read a thresholds JSON written by ``save_thresholds``; a bad file raises DataError."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read thresholds JSON ({exc})") from None
    try:
        return Thresholds(tau1=float(obj["tau1"]), tau2=float(obj["tau2"]), details=dict(obj.get("details", {})))
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: not a valid thresholds file ({exc})") from None
