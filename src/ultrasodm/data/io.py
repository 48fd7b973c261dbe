"""Read and write TUS-REC files (docs/tusrec_format.md): calibration CSV, scan HDF5 files,
landmark HDF5 files, and the two folder layouts.

Training layout::

    <root>/frames_transfs/<sub>/<scan>.h5    'frames' [N,H,W] uint8, 'tforms' [N,4,4] (+ 'sim_events')
    <root>/landmarks/landmark_<sub>.h5       one dataset per scan (key = scan name), int [L,3]
    <root>/calib_matrix.csv

Validation / test layout::

    <root>/frames/<sub>/<scan>.h5            'frames' only
    <root>/transfs/<sub>/<scan>.h5           'tforms' only
    <root>/landmark/landmark_<sub>.h5        (2025: 'landmarks/')
    <root>/calib_matrix.csv
    <root>/dataset_keys.h5                   keys 'sub%03d__%s'

Every reader raises ``DataError("<path>: <what is wrong>")`` for bad or missing files; every writer
goes through ``atomic_path`` so a killed job leaves no half-written file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import h5py
import numpy as np

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path

CALIB_FILE = "calib_matrix.csv"
DATASET_KEYS_FILE = "dataset_keys.h5"
CALIB_HEADER_S = "scaling_from_pixel_to_mm"
CALIB_HEADER_C = "spatial_calibration_from_image_coordinate_system_to_tracking_tool_coordinate_system"
EVENTS_KEY = "sim_events"

PathLike = str | os.PathLike


# --------------------------------------------------------------------------- calibration
def read_calib(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read ``calib_matrix.csv`` -> (S, C), both float64 (4, 4).

    Ten lines: a header, the 4x4 pixel->mm scaling S, a header, the 4x4 image->tool calibration C.
    The header texts are not compared (only required to be text), so a renamed header in a future
    release does not stop a run; the numbers are checked.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise DataError(f"{path}: cannot read calibration file ({exc.strerror or exc})") from None
    lines = [ln.strip() for ln in text.splitlines()]
    while lines and not lines[-1]:  # tolerate trailing blank lines only
        lines.pop()
    if len(lines) != 10:
        raise DataError(f"{path}: calibration CSV must have 10 lines, found {len(lines)}")
    for idx in (0, 5):
        if _parse_row(lines[idx]) is not None or not lines[idx]:
            raise DataError(f"{path}: line {idx + 1} must be a header, found {lines[idx]!r}")
    mats = []
    for start in (1, 6):
        rows = []
        for k in range(start, start + 4):
            row = _parse_row(lines[k])
            if row is None or len(row) != 4:
                raise DataError(f"{path}: line {k + 1} must hold 4 comma-separated numbers, found {lines[k]!r}")
            rows.append(row)
        mats.append(np.array(rows, dtype=np.float64))
    S, C = mats
    if not (np.isfinite(S).all() and np.isfinite(C).all()):
        raise DataError(f"{path}: calibration contains non-finite values")
    return S, C


def _parse_row(line: str) -> list[float] | None:
    try:
        return [float(v) for v in line.split(",")]
    except ValueError:
        return None


def _fmt(v: float) -> str:
    # Shortest text that reads back to the same double; integral values as plain integers.
    v = float(v)
    return str(int(v)) if v.is_integer() else repr(v)


def write_calib(path: PathLike, S: np.ndarray, C: np.ndarray) -> None:
    """Write S and C in the exact 10-line ``calib_matrix.csv`` format."""
    S = np.asarray(S, dtype=np.float64)
    C = np.asarray(C, dtype=np.float64)
    if S.shape != (4, 4) or C.shape != (4, 4):
        raise ValueError(f"S and C must be 4x4, got {S.shape} and {C.shape}")
    lines = [CALIB_HEADER_S, *(",".join(_fmt(v) for v in row) for row in S)]
    lines += [CALIB_HEADER_C, *(",".join(_fmt(v) for v in row) for row in C)]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- scans
def _open_h5(path: Path) -> h5py.File:
    if not path.exists():
        raise DataError(f"{path}: file not found")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DataError(f"{path}: cannot open as HDF5 ({exc})") from None


def _read_dataset(path: Path, key: str) -> np.ndarray:
    with _open_h5(path) as f:
        if key not in f or not isinstance(f[key], h5py.Dataset):
            raise DataError(f"{path}: missing dataset '{key}' (found: {', '.join(sorted(f.keys())) or 'none'})")
        try:
            return f[key][()]
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: cannot read dataset '{key}' ({exc})") from None


def read_frames(path: PathLike) -> np.ndarray:
    """'frames' of a scan file: uint8 (N, H, W)."""
    path = Path(path)
    frames = _read_dataset(path, "frames")
    if frames.ndim != 3 or frames.dtype != np.uint8:
        raise DataError(f"{path}: 'frames' must be uint8 [N,H,W], found {frames.dtype} {list(frames.shape)}")
    return frames


def read_tforms(path: PathLike) -> np.ndarray:
    """'tforms' of a scan file: float64 (N, 4, 4)."""
    path = Path(path)
    tforms = _read_dataset(path, "tforms")
    if tforms.ndim != 3 or tforms.shape[1:] != (4, 4) or not np.issubdtype(tforms.dtype, np.number):
        raise DataError(f"{path}: 'tforms' must be numeric [N,4,4], found {tforms.dtype} {list(tforms.shape)}")
    return tforms.astype(np.float64)


def read_events(path: PathLike) -> np.ndarray | None:
    """Simulator event codes 'sim_events' uint8 (N,) of a scan file, or None (real data lack them)."""
    path = Path(path)
    with _open_h5(path) as f:
        if EVENTS_KEY not in f:
            return None
        return np.asarray(f[EVENTS_KEY][()], dtype=np.uint8)


def read_scan(path: PathLike, tforms_path: PathLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a scan -> (frames uint8 (N, H, W), tforms float64 (N, 4, 4)).

    ``path`` holds both datasets (training layout); in the validation/test layout pass the
    ``transfs/`` file as ``tforms_path``.
    """
    path = Path(path)
    tpath = Path(tforms_path) if tforms_path is not None else path
    frames = read_frames(path)
    tforms = read_tforms(tpath)
    if len(frames) != len(tforms):
        raise DataError(f"{tpath}: 'tforms' has {len(tforms)} rows, 'frames' has {len(frames)}")
    return frames, tforms


def write_scan(
    path: PathLike,
    frames: np.ndarray | None,
    tforms: np.ndarray | None,
    extra: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write a scan file: 'frames' uint8 (N, H, W) in one-frame chunks, uncompressed, and 'tforms'
    float64 (N, 4, 4); ``extra`` adds datasets (e.g. ``{"sim_events": uint8 (N,)}``).

    Pass ``frames=None`` or ``tforms=None`` to write the validation/test layout's single-dataset
    files. Creation times are not stored, so identical arrays give byte-identical files.
    """
    datasets: dict[str, np.ndarray] = {}
    if frames is not None:
        frames = np.asarray(frames)
        if frames.ndim != 3 or frames.dtype != np.uint8:
            raise ValueError(f"frames must be uint8 [N,H,W], got {frames.dtype} {frames.shape}")
        datasets["frames"] = frames
    if tforms is not None:
        tforms = np.asarray(tforms, dtype=np.float64)
        if tforms.ndim != 3 or tforms.shape[1:] != (4, 4):
            raise ValueError(f"tforms must be [N,4,4], got {tforms.shape}")
        datasets["tforms"] = tforms
    for key, value in (extra or {}).items():
        datasets[key] = np.asarray(value)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w", track_order=False) as f:
            for key, value in datasets.items():
                chunks = (1, *value.shape[1:]) if key == "frames" and len(value) else None
                f.create_dataset(key, data=value, chunks=chunks, track_times=False)


# --------------------------------------------------------------------------- landmarks
def read_landmarks(path: PathLike) -> dict[str, np.ndarray]:
    """``landmark_<sub>.h5`` -> {scan name: int64 (L, 3) rows (frame from 0, x from 1, y from 1)}."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    with _open_h5(path) as f:
        for key in sorted(f.keys()):
            if not isinstance(f[key], h5py.Dataset):
                raise DataError(f"{path}: '{key}' is not a dataset")
            arr = np.asarray(f[key][()])
            if arr.ndim != 2 or arr.shape[1] != 3 or not np.issubdtype(arr.dtype, np.number):
                raise DataError(f"{path}: landmarks '{key}' must be numeric [L,3], found {arr.dtype} {list(arr.shape)}")
            if not np.issubdtype(arr.dtype, np.integer):
                if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
                    raise DataError(f"{path}: landmarks '{key}' must hold whole numbers")
            out[key] = arr.astype(np.int64)
    return out


def write_landmarks(path: PathLike, mapping: Mapping[str, np.ndarray]) -> None:
    """Write {scan name: int (L, 3)} as one int64 dataset per scan."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for key in sorted(mapping):
                arr = np.asarray(mapping[key], dtype=np.int64)
                if arr.ndim != 2 or arr.shape[1] != 3:
                    raise ValueError(f"landmarks of {key} must be [L,3], got {arr.shape}")
                f.create_dataset(key, data=arr, track_times=False)


# --------------------------------------------------------------------------- layouts
def scan_key(subject: str, scan: str) -> str:
    """'sub%03d__%s', e.g. ``scan_key("000", "LH_Par_L_DtP") == "sub000__LH_Par_L_DtP"``."""
    return f"sub{int(subject):03d}__{scan}"


@dataclass(frozen=True)
class ScanRef:
    """Where one scan's files are. ``tforms_path == frames_path`` in the training layout."""

    key: str
    subject: str
    scan: str
    frames_path: Path
    tforms_path: Path
    landmarks_path: Path | None  # the subject's landmark file, if it exists


@dataclass
class Scan:
    ref: ScanRef
    frames: np.ndarray  # uint8 (N, H, W)
    tforms: np.ndarray  # float64 (N, 4, 4)
    landmarks: np.ndarray | None  # int64 (L, 3) or None
    events: np.ndarray | None  # uint8 (N,) simulator events, or None (real data)


def detect_layout(root: PathLike) -> str:
    """'train' (frames_transfs/) or 'eval' (frames/ + transfs/); DataError otherwise."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset root not found")
    if (root / "frames_transfs").is_dir():
        return "train"
    if (root / "frames").is_dir() and (root / "transfs").is_dir():
        return "eval"
    raise DataError(f"{root}: neither frames_transfs/ (training layout) nor frames/ + transfs/ found")


def calib_path(root: PathLike) -> Path:
    return Path(root) / CALIB_FILE


def _landmark_dir(root: Path, layout: str) -> Path | None:
    names = ["landmarks", "landmark"] if layout == "train" else ["landmark", "landmarks"]
    for name in names:
        if (root / name).is_dir():
            return root / name
    return None


def _subject_dirs(base: Path, problems: list[str]) -> list[Path]:
    subs = []
    for d in sorted(p for p in base.iterdir() if p.is_dir()):
        if not d.name.isdigit():
            problems.append(f"{d}: subject folder name must be a number like '000'")
            continue
        subs.append(d)
    return subs


def scan_inventory(root: PathLike) -> tuple[list[ScanRef], list[str]]:
    """All scans of a dataset root, sorted by subject then scan name, plus one line per
    dataset-level problem (``path: what is wrong``). In the validation/test layout a scan named by
    ``dataset_keys.h5`` or present in only one of frames/ and transfs/ is listed with the missing
    path (see ``missing_files``). ``list_scans`` raises; ``validate`` reports every problem."""
    root = Path(root)
    layout = detect_layout(root)
    problems: list[str] = []
    lm_dir = _landmark_dir(root, layout)

    def lm_path(subject: str) -> Path | None:
        if lm_dir is None:
            return None
        p = lm_dir / f"landmark_{subject}.h5"
        return p if p.exists() else None

    refs: list[ScanRef] = []
    if layout == "train":
        for sub in _subject_dirs(root / "frames_transfs", problems):
            files = sorted(sub.glob("*.h5"))
            if not files:
                problems.append(f"{sub}: no scan files (*.h5)")
            for f in files:
                refs.append(ScanRef(scan_key(sub.name, f.stem), sub.name, f.stem, f, f, lm_path(sub.name)))
        return refs, problems

    frames_root, tforms_root = root / "frames", root / "transfs"
    found: dict[str, tuple[str, str]] = {}
    for base in (frames_root, tforms_root):
        for sub in _subject_dirs(base, problems):
            for f in sorted(sub.glob("*.h5")):
                found[scan_key(sub.name, f.stem)] = (sub.name, f.stem)
    keys_file = root / DATASET_KEYS_FILE
    if keys_file.exists():
        try:
            with h5py.File(keys_file, "r") as kf:
                listed = list(kf.keys())
        except OSError as exc:
            problems.append(f"{keys_file}: cannot open as HDF5 ({exc})")
            listed = []
        for key in listed:
            subject, sep, scan = key.partition("__")
            if not (sep and subject.startswith("sub") and subject[3:].isdigit() and scan):
                problems.append(f"{keys_file}: key {key!r} is not of the form 'sub%03d__<scan>'")
                continue
            # the folder keeps the subject's own spelling when it exists on disk ("050")
            found.setdefault(key, (f"{int(subject[3:]):03d}", scan))
    for key in sorted(found, key=lambda k: (found[k][0], found[k][1])):
        subject, scan = found[key]
        fp = frames_root / subject / f"{scan}.h5"
        tp = tforms_root / subject / f"{scan}.h5"
        # kept even when a file is missing: callers report it by name (``missing_files``)
        refs.append(ScanRef(key, subject, scan, fp, tp, lm_path(subject)))
    return refs, problems


def missing_files(ref: ScanRef) -> list[str]:
    """One line per file of the scan that does not exist."""
    paths = dict.fromkeys([ref.frames_path, ref.tforms_path])
    return [f"{p}: file not found (scan {ref.key})" for p in paths if not Path(p).exists()]


def list_scans(root: PathLike) -> list[ScanRef]:
    """Scans of a dataset root in sorted order (subjects, then scan names); detects the layout.
    Raises DataError naming the missing files."""
    refs, problems = scan_inventory(root)
    problems = problems + [line for ref in refs for line in missing_files(ref)]
    if problems:
        raise DataError(problems[0] if len(problems) == 1 else f"{problems[0]} (and {len(problems) - 1} more problems)")
    if not refs:
        raise DataError(f"{root}: no scans found")
    return refs


def load_scan(ref: ScanRef) -> Scan:
    """Read one scan's frames, poses, landmarks (None if absent) and simulator events (None if absent)."""
    frames, tforms = read_scan(ref.frames_path, ref.tforms_path)
    landmarks = None
    if ref.landmarks_path is not None:
        landmarks = read_landmarks(ref.landmarks_path).get(ref.scan)
    return Scan(ref, frames, tforms, landmarks, read_events(ref.frames_path))


def frames_shape(ref: ScanRef) -> tuple[int, int, int]:
    """(N, H, W) of a scan's 'frames' without reading the pixels."""
    try:
        with h5py.File(ref.frames_path, "r") as f:
            shape = tuple(int(v) for v in f["frames"].shape)
    except (OSError, KeyError) as exc:
        raise DataError(f"{ref.frames_path}: cannot read the shape of 'frames' ({exc})") from None
    if len(shape) != 3:
        raise DataError(f"{ref.frames_path}: 'frames' must be [N,H,W], found {list(shape)}")
    return shape  # type: ignore[return-value]
