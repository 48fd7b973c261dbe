"""Image and optical-flow diagnostics of each frame, the evidence the prompt generator reasons on.

Raw features of frame t (``frame_features``), from the frame (model resolution) and the flow from
frame t-1 to t (docs/design.md: channel 0 = dx, +x = content moving right, pixels), the flow turned
into millimetres with the model-resolution pixel spacing (``pixel_mm`` = S_model's diagonal), so
that the rules do not depend on the resolution the model runs at:
- brightness:   mean intensity (0..255)
- log_left, log_right: log(1 + mean intensity) of the left and the right image half; a dark
                lateral wedge (lost acoustic contact on one side) lowers one of them, a global gain
                change lowers both alike
- sharpness:    variance of the Laplacian divided by brightness^2 (gain-invariant); motion blur
                lowers it
- flow_speed:   mean flow magnitude over the imaged (non-black) pixels, mm/frame
- flow_dx:      mean horizontal flow over the imaged pixels, mm/frame (signed)
- decorrelation: 1 - normalised cross-correlation of frame t with frame t-1 (0 for frame 0): speckle
                decorrelates with elevational (out-of-plane) motion, which the in-plane flow does not
                see, so fast sweeps across the image plane show here
- elevational_decorrelation: the same after the flow has compensated the in-plane motion (frame t
                warped back onto frame t-1), as sqrt(1 - NCC) per depth band and image half, averaged
                (``ultrasodm.priors.flow.compensated_decorrelation``; 0 for frame 0): what is left is
                the elevational motion alone. A rapid Per sweep shows here and not in the flow speed
                (Per sweeps' training frames, median: 0.39 in rapid motion, 0.25 otherwise)

Relative features (``relative_features``) compare each frame with a causal baseline, the median of
the previous ``history`` frames, so the same numbers come out offline and in the streaming API
(no look-ahead), and scan-to-scan differences in anatomy and gain cancel:
- brightness_ratio = brightness / baseline
- side_asymmetry   = (log_left - baseline) - (log_right - baseline): < 0 when the left half got
                     darker than the right one (log ratio of the two halves' changes)
- sharpness_ratio  = sharpness / baseline
- speed_ratio      = flow_speed / max(baseline, speed_floor)
- dx_jump          = flow_dx - baseline (mm/frame)
- decorrelation_ratio = decorrelation / max(baseline, decorrelation_floor)
- elevational_decorrelation: the frame's own value, passed on: speckle decorrelates with
                     elevational displacement at a rate set by the transducer's beam, not by the scan,
                     so its level means something without a baseline
- elevational_ratio = elevational_decorrelation / max(baseline, decorrelation_floor)
Frames without history (frame 0) get the neutral values 1, 0, 1, 1, 0, 1, 0, 1.

"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Mapping

import cv2
import numpy as np

from ultrasodm.priors.flow import compensated_decorrelation

RAW_FEATURES = (
    "brightness",
    "log_left",
    "log_right",
    "sharpness",
    "flow_speed",
    "flow_dx",
    "decorrelation",
    "elevational_decorrelation",
)
_IMAGE_FEATURES = ("brightness", "log_left", "log_right", "sharpness")  # RAW_FEATURES that need no flow
RELATIVE_FEATURES = (
    "brightness_ratio",
    "side_asymmetry",
    "sharpness_ratio",
    "speed_ratio",
    "dx_jump",
    "decorrelation_ratio",
    "elevational_decorrelation",
    "elevational_ratio",
)
NEUTRAL = {
    "brightness_ratio": 1.0,
    "side_asymmetry": 0.0,
    "sharpness_ratio": 1.0,
    "speed_ratio": 1.0,
    "dx_jump": 0.0,
    "decorrelation_ratio": 1.0,
    "elevational_decorrelation": 0.0,
    "elevational_ratio": 1.0,
}

_EPS = 1e-6
# Pixels at or below this grey level are the black background outside the fan (or lost signal):
# the flow there is meaningless, so flow averages skip them.
_IMAGED_LEVEL = 8
# Decorrelation of two consecutive frames of a resting probe is close to 0 (only the noise): this floor
# keeps decorrelation_ratio finite there.
_DECORRELATION_FLOOR = 1e-3


def decorrelation(prev: np.ndarray, frame: np.ndarray) -> float:
    """1 - normalised cross-correlation of two frames (0: identical up to gain and offset)."""
    a = np.asarray(prev, dtype=np.float64).ravel()
    b = np.asarray(frame, dtype=np.float64).ravel()
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a @ a) * (b @ b)))
    return 1.0 - float(a @ b) / den if den > _EPS else 0.0


def frame_features(
    frame: np.ndarray, flow: np.ndarray | None, pixel_mm=(1.0, 1.0), prev: np.ndarray | None = None
) -> dict[str, float]:
    """(h, w) frame (uint8 or float in 0..255), (2, h, w) flow into it in pixels (None for frame 0),
    ``pixel_mm`` = (x, y) pixel spacing in mm, ``prev`` the frame before (None for frame 0)."""
    img = np.asarray(frame, dtype=np.float32)
    h, w = img.shape
    half = max(w // 2, 1)
    brightness = float(img.mean())
    lap = cv2.Laplacian(img, cv2.CV_32F, ksize=3)
    feats = {
        "brightness": brightness,
        "log_left": float(np.log1p(img[:, :half].mean())),
        "log_right": float(np.log1p(img[:, w - half :].mean())),
        "sharpness": float(lap.var()) / (brightness**2 + _EPS),
        "flow_speed": 0.0,
        "flow_dx": 0.0,
        "decorrelation": decorrelation(prev, img) if prev is not None else 0.0,
        "elevational_decorrelation": 0.0,
    }
    if flow is not None:
        flow = np.asarray(flow, dtype=np.float32)
        if prev is not None:
            feats["elevational_decorrelation"] = float(
                compensated_decorrelation(np.asarray(prev, dtype=np.float32), img, flow).mean()
            )
        imaged = img > _IMAGED_LEVEL
        if imaged.sum() < 16:  # an all-dark frame: use every pixel rather than none
            imaged = np.ones_like(imaged)
        dx_mm, dy_mm = flow[0] * float(pixel_mm[0]), flow[1] * float(pixel_mm[1])
        feats["flow_speed"] = float(np.hypot(dx_mm, dy_mm)[imaged].mean())
        feats["flow_dx"] = float(dx_mm[imaged].mean())
    return feats


@dataclass
class CausalBaseline:
    """Running median of raw features over the last ``history`` frames (the streaming state)."""

    history: int = 30
    speed_floor: float = 0.05  # mm/frame: keeps speed_ratio finite when the probe rests

    def __post_init__(self):
        if self.history < 1:
            raise ValueError(f"history must be >= 1, got {self.history}")
        self._past: deque = deque(maxlen=self.history)

    def update(self, feats: dict[str, float], has_flow: bool = True, include: bool = True) -> dict[str, float]:
        """Relative features of this frame against the previous frames, then add it to the history
        (``include=False``: leave it out, so that the baseline does not take in a suspect frame)."""
        rel = dict(NEUTRAL)
        if self._past:
            # the image features' baseline over every past frame; the flow features' below over
            # the frames that had flow
            base = {k: float(np.median([p[k] for p in self._past])) for k in _IMAGE_FEATURES}
            rel["brightness_ratio"] = feats["brightness"] / max(base["brightness"], _EPS)
            rel["side_asymmetry"] = (feats["log_left"] - base["log_left"]) - (feats["log_right"] - base["log_right"])
            rel["sharpness_ratio"] = feats["sharpness"] / max(base["sharpness"], _EPS)
            if has_flow:
                rel["elevational_decorrelation"] = feats["elevational_decorrelation"]  # needs no baseline
                flow_past = [p for p in self._past if p["_has_flow"]]
                if flow_past:
                    speed = float(np.median([p["flow_speed"] for p in flow_past]))
                    dx = float(np.median([p["flow_dx"] for p in flow_past]))
                    rel["speed_ratio"] = feats["flow_speed"] / max(speed, self.speed_floor)
                    rel["dx_jump"] = feats["flow_dx"] - dx
                    dec = float(np.median([p["decorrelation"] for p in flow_past]))
                    rel["decorrelation_ratio"] = feats["decorrelation"] / max(dec, _DECORRELATION_FLOOR)
                    elev = float(np.median([p["elevational_decorrelation"] for p in flow_past]))
                    rel["elevational_ratio"] = feats["elevational_decorrelation"] / max(elev, _DECORRELATION_FLOOR)
        if include:
            self._past.append({**feats, "_has_flow": has_flow})
        return rel


def held_relative_features(
    raw: Mapping[str, np.ndarray], include: np.ndarray, history: int = 30, speed_floor: float = 0.05
) -> dict[str, np.ndarray]:
    """The relative features of consecutive frames with flow (frame 1 on) against a baseline that
    takes in only the frames with ``include`` true: ``raw`` {RAW_FEATURES name: (n,)} -> {name: (n,)}.
    Each frame is compared with the included frames before it, so the same numbers come out when a
    stream decides ``include`` frame by frame. The first frame has no history (NEUTRAL)."""
    include = np.asarray(include, dtype=bool)
    n = len(include)
    baseline = CausalBaseline(history, speed_floor)
    out = {k: np.zeros(n) for k in RELATIVE_FEATURES}
    cols = {k: np.asarray(raw[k], dtype=np.float64) for k in RAW_FEATURES}
    for t in range(n):
        rel = baseline.update({k: float(v[t]) for k, v in cols.items()}, has_flow=True, include=bool(include[t]))
        for k in RELATIVE_FEATURES:
            out[k][t] = rel[k]
    return out


def relative_features(
    frames: np.ndarray, flow: np.ndarray, history: int = 30, speed_floor: float = 0.05, pixel_mm=(1.0, 1.0)
) -> dict[str, np.ndarray]:
    """Whole scan: (N, h, w) frames, (N-1, 2, h, w) flow (px) -> {raw and relative feature: (N,)}."""
    n = len(frames)
    if flow.shape[0] != n - 1:
        raise ValueError(f"flow has {flow.shape[0]} pairs for {n} frames (expected {n - 1})")
    baseline = CausalBaseline(history, speed_floor)
    out = {k: np.zeros(n) for k in (*RAW_FEATURES, *RELATIVE_FEATURES)}
    for t in range(n):
        feats = frame_features(frames[t], flow[t - 1] if t > 0 else None, pixel_mm, frames[t - 1] if t > 0 else None)
        rel = baseline.update(feats, has_flow=t > 0)
        for k, v in {**feats, **rel}.items():
            out[k][t] = v
    return out
