"""The prediction window of a variant: a number of frames, or ``"scan"``, one window over the whole
scan (a causal temporal module then carries its state from the first pair to the last).

Pure Python, used from the config plans (rules), the trainer (which records the window in model.pt)
and the predictors.
"""

from __future__ import annotations

from typing import Any

from ultrasodm.core.errors import ConfigError

WHOLE_SCAN = "scan"


def parse_window(value: Any) -> int | str:
    """A window setting as the code holds it: an int >= 2, or ``WHOLE_SCAN``."""
    if value == WHOLE_SCAN:
        return WHOLE_SCAN
    try:
        window = int(value)
    except (TypeError, ValueError):
        raise ConfigError(f"window: expected a number of frames (>= 2) or {WHOLE_SCAN!r}, got {value!r}") from None
    if window < 2 or window != value:
        raise ConfigError(f"window: expected a number of frames (>= 2) or {WHOLE_SCAN!r}, got {value!r}")
    return window


def window_length(window: int | str, n_frames: int) -> int:
    """Frames per window on a scan of ``n_frames``: the whole scan for ``WHOLE_SCAN`` or a scan
    shorter than the window."""
    return int(n_frames) if window == WHOLE_SCAN else min(int(window), int(n_frames))
