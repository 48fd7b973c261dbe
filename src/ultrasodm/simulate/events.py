"""Acquisition events injected into a sweep, labelled per frame (dataset ``sim_events``, uint8 [N]).

Codes (docs/design.md): 0 none, 1 rapid_motion, 2 poor_contact, 3 gain, 4 slip_left, 5 slip_right.

- rapid_motion: probe speed x3-5 for 5-15 frames, each frame blurred (average of sub-frame slices
  along the motion) -> "Slow down probe";
- poor_contact: a lateral wedge (20-45 % of the fan's angle, one side) loses acoustic contact and
  goes dark for 8-20 frames -> "Increase contact pressure";
- gain: the whole frame's brightness x0.6-0.8 or x1.2-1.4 for 10-30 frames;
- slip_left / slip_right: a sudden 2-5 mm jump of the probe towards the image's left (-x) / right
  (+x) edge over 2 frames -> "Rescan left/right boundary".

Short back-and-forth reversals of the sweep direction are scheduled here too (not events: label 0),
so that nothing overlaps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ultrasodm.simulate.render import FrameEffects

EVENT_NAMES = ("none", "rapid_motion", "poor_contact", "gain", "slip_left", "slip_right")
EVENT_CODES = {name: code for code, name in enumerate(EVENT_NAMES)}
EVENT_PROMPTS = {
    "rapid_motion": "Slow down probe",
    "poor_contact": "Increase contact pressure",
    "slip_left": "Rescan left boundary",
    "slip_right": "Rescan right boundary",
}

# (min, max) frames of each kind of interval
DURATIONS = {"rapid_motion": (5, 15), "poor_contact": (8, 20), "gain": (10, 30), "slip": (2, 2), "reversal": (6, 14)}
GAP_FRAMES = 3  # at least this many quiet frames between two intervals


@dataclass(frozen=True)
class Interval:
    kind: str  # rapid_motion | poor_contact | gain | slip | reversal
    start: int  # first frame
    length: int
    params: dict = field(default_factory=dict)

    @property
    def frames(self) -> range:
        return range(self.start, self.start + self.length)

    @property
    def code(self) -> int:
        if self.kind == "reversal":
            return 0
        if self.kind == "slip":
            return EVENT_CODES["slip_left" if self.params["side"] < 0 else "slip_right"]
        return EVENT_CODES[self.kind]


def schedule(rng: np.random.Generator, n_frames: int, rates: dict, reversals_per_100_frames: float) -> list[Interval]:
    """Random non-overlapping intervals; counts ~ Poisson(rate * n_frames / 100) per kind.

    Frame 0 (the reference of every label) and the last frame are never part of an interval; an
    interval that finds no free place after a few tries is dropped.
    """
    wanted = [("reversal", reversals_per_100_frames)] + [
        (k, float(rates.get(k, 0.0))) for k in ("rapid_motion", "poor_contact", "gain", "slip")
    ]
    taken = np.zeros(n_frames, dtype=bool)
    out: list[Interval] = []
    for kind, rate in wanted:
        for _ in range(int(rng.poisson(rate * n_frames / 100.0))):
            lo, hi = DURATIONS[kind]
            length = int(rng.integers(lo, hi + 1))
            params = _params(rng, kind)
            for _try in range(20):
                last_start = n_frames - 1 - length  # keep the last frame free
                if last_start < 2:
                    break
                start = int(rng.integers(2, last_start + 1))
                a, b = max(0, start - GAP_FRAMES), min(n_frames, start + length + GAP_FRAMES)
                if not taken[a:b].any():
                    taken[start : start + length] = True
                    out.append(Interval(kind, start, length, params))
                    break
    return sorted(out, key=lambda iv: iv.start)


def _params(rng: np.random.Generator, kind: str) -> dict:
    if kind == "rapid_motion":
        return {"speed_factor": float(rng.uniform(3.0, 5.0))}
    if kind == "poor_contact":
        return {"side": int(rng.choice([-1, 1])), "fraction": float(rng.uniform(0.2, 0.45))}
    if kind == "gain":
        return {"factor": float(rng.choice([-1, 1]) * rng.uniform(0.2, 0.4) + 1.0)}
    if kind == "slip":
        return {"side": int(rng.choice([-1, 1])), "distance_mm": float(rng.uniform(2.0, 5.0))}
    return {}


def event_labels(intervals: list[Interval], n_frames: int) -> np.ndarray:
    """uint8 [N] codes (EVENT_NAMES)."""
    labels = np.zeros(n_frames, dtype=np.uint8)
    for iv in intervals:
        labels[iv.start : iv.start + iv.length] = iv.code
    return labels


def frame_effects(intervals: list[Interval], n_frames: int) -> FrameEffects:
    """Image-side effects (gain, contact-loss wedge) per frame; motion effects live in trajectory.py."""
    gain = np.ones(n_frames)
    side = np.zeros(n_frames, dtype=np.int64)
    frac = np.zeros(n_frames)
    for iv in intervals:
        sl = slice(iv.start, iv.start + iv.length)
        if iv.kind == "gain":
            gain[sl] = iv.params["factor"]
        elif iv.kind == "poor_contact":
            side[sl] = iv.params["side"]
            frac[sl] = iv.params["fraction"]
    return FrameEffects(gain=gain, wedge_side=side, wedge_frac=frac)
