"""A tiny TUS-REC dataset written with ultrasodm.data.io, for the data-layer tests (not a simulator:
random frames and a smooth random probe path are enough to exercise I/O, labels and checks)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ultrasodm.core import geometry
from ultrasodm.data import io

# Public TUS-REC calibration (docs tusrec_format.md), S rescaled below for the tiny frames.
S_FULL = np.diag([0.229389190673828, 0.220979690551758, 1.0, 1.0])
C_TUSREC = np.array(
    [
        [0.231064671309448, -0.21805203504134, 0.948189025293473, -70.7413291931152],
        [-0.190847036221471, -0.965787272832032, -0.175591436013112, -80.6505661010742],
        [0.954036962825936, -0.140386087807861, -0.264773903381482, -46.1766223907471],
        [0, 0, 0, 1],
    ]
)
H, W = 24, 32
SCANS = ("LH_Par_L_DtP", "RH_Per_C_PtD")


def tiny_S(h: int = H, w: int = W) -> np.ndarray:
    return S_FULL @ np.diag([640 / w, 480 / h, 1, 1])


def random_tforms(rng: np.random.Generator, n: int) -> np.ndarray:
    """Tracker poses (N, 4, 4) of a probe drifting ~0.5 mm per frame with small rotations."""
    steps = np.column_stack([rng.normal(0, 0.01, (n - 1, 3)), rng.normal([0, 0, 0.5], 0.05, (n - 1, 3))])
    local = geometry.params_to_matrix(steps)  # image-mm motion between frames
    start = geometry.params_to_matrix(np.r_[rng.uniform(-1, 1, 3), rng.uniform(-100, 100, 3)])
    image_path = geometry.chain_local(local)  # T_{0<-i}
    # tforms[i] = T_0 C T_{0<-i} C^-1, so that C^-1 T_0^-1 T_i C = T_{0<-i}
    return start @ C_TUSREC @ image_path @ np.linalg.inv(C_TUSREC)


def make_tiny_dataset(
    root, n_subjects: int = 3, n_frames: int = 20, seed: int = 0, layout: str = "train", first_subject: int = 0
) -> Path:
    """Write a valid tiny dataset in the training ('train') or validation/test ('eval') layout."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    io.write_calib(root / "calib_matrix.csv", tiny_S(), C_TUSREC)
    keys = []
    for s in range(first_subject, first_subject + n_subjects):
        sub = f"{s:03d}"
        landmarks = {}
        for scan in SCANS:
            frames = rng.integers(0, 256, (n_frames, H, W), dtype=np.uint8)
            tforms = random_tforms(rng, n_frames)
            events = rng.integers(0, 6, n_frames).astype(np.uint8)
            if layout == "train":
                io.write_scan(root / "frames_transfs" / sub / f"{scan}.h5", frames, tforms, {"sim_events": events})
            else:
                io.write_scan(root / "frames" / sub / f"{scan}.h5", frames, None)
                io.write_scan(root / "transfs" / sub / f"{scan}.h5", None, tforms)
            landmarks[scan] = np.column_stack(
                [rng.integers(1, n_frames, 4), rng.integers(1, W + 1, 4), rng.integers(1, H + 1, 4)]
            )
            keys.append(io.scan_key(sub, scan))
        lm_dir = "landmarks" if layout == "train" else "landmark"
        io.write_landmarks(root / lm_dir / f"landmark_{sub}.h5", landmarks)
    if layout == "eval":
        import h5py

        with h5py.File(root / "dataset_keys.h5", "w") as f:
            for k in keys:
                f.create_dataset(k, data=np.zeros(1))
    return root
