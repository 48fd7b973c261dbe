"""Landmarks of a simulated scan: pixels on visible anatomical structures.

TUS-REC landmarks are anatomical points marked on frames (never frame 0), used to score the
reconstruction (docs/tusrec_format.md). Here they are drawn on event-free frames >= 1 at pixels that
show a fascia line, a vessel lumen or the bone surface, well inside the fan and not in a shadow, so
a reader of the frame could find them too. Rows are (frame, x, y) with x, y 1-based.
"""

from __future__ import annotations

import numpy as np

from ultrasodm.simulate.phantom import LANDMARK_LABELS

MIN_TRANSMISSION = 0.3  # not in an acoustic shadow
EDGE_MARGIN_PX = 2  # away from the fan's border


def pick_landmarks(
    rng: np.random.Generator, labels: np.ndarray, transmission: np.ndarray, events: np.ndarray, n_landmarks: int
) -> np.ndarray:
    """int64 (L, 3) rows (frame, x, y) sorted by frame; L = n_landmarks unless no frame shows any
    structure (then fewer). ``labels`` int8 [N, H, W], ``transmission`` [N, H, W], ``events`` [N]."""
    N, H, W = labels.shape
    visible = np.isin(labels, LANDMARK_LABELS) & (transmission >= MIN_TRANSMISSION)
    m = EDGE_MARGIN_PX
    inner = np.zeros((H, W), dtype=bool)
    inner[m : H - m, m : W - m] = True
    # away from the fan's border: every neighbour within the margin is inside the fan
    in_fan = labels != 0
    for dy in range(-m, m + 1):
        for dx in range(-m, m + 1):
            in_fan = in_fan & np.roll(np.roll(labels != 0, dy, axis=1), dx, axis=2)
    visible &= in_fan & inner[None]
    eligible = [i for i in range(1, N) if events[i] == 0 and visible[i].any()]
    if not eligible:
        return np.zeros((0, 3), dtype=np.int64)
    rows = []
    for _ in range(int(n_landmarks)):
        i = int(eligible[int(rng.integers(len(eligible)))])
        kinds = [k for k in LANDMARK_LABELS if (visible[i] & (labels[i] == k)).any()]
        kind = kinds[int(rng.integers(len(kinds)))]  # each kind of structure equally likely
        ys, xs = np.nonzero(visible[i] & (labels[i] == kind))
        j = int(rng.integers(len(ys)))
        rows.append((i, int(xs[j]) + 1, int(ys[j]) + 1))
    return np.array(sorted(rows), dtype=np.int64).reshape(-1, 3)
