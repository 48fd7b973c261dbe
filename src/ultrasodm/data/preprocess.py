"""Per-split cache at model resolution with the labels precomputed (format: docs/design.md).

::

    / attrs: image_size (h, w); orig_size (H, W); S_orig [4,4]; S_model [4,4]; C [4,4]; split; dataset
    /scans/<key>/frames        uint8   [N,h,w]   cv2.INTER_AREA, chunks of one frame, uncompressed
    /scans/<key>/tforms        float64 [N,4,4]   raw tracker poses
    /scans/<key>/global        float64 [N,4,4]   T_{0<-i} (image mm, resolution independent)
    /scans/<key>/local         float64 [N-1,4,4] T_{i-1<-i}
    /scans/<key>/local_params  float64 [N-1,6]   6-DoF of local (ZYX rad, mm)
    /scans/<key>/landmarks     int64   [L,3]     ORIGINAL pixels, if present
    /scans/<key>/events        uint8   [N]       simulator events, if present
    /scans/<key> attrs: subject, scan, n_frames

Uncompressed one-frame chunks because random 8-frame clips then read at > 1,000 clips/s while
compression saves only 1.3-2x (docs cpu_budget.md).

``S_model`` maps model pixels to image mm. A model pixel x' covers original pixels
(x'-1) r + 1 .. x' r (r = W / w), so its centre is the original pixel x = r x' + (1 - r) / 2:
``S_model = S_orig @ A`` with A = [[r_x, 0, 0, (1-r_x)/2], [0, r_y, 0, (1-r_y)/2], [0,0,1,0], [0,0,0,1]].
Its diagonal is S rescaled by r; the small offset (under half an original pixel) keeps a model
pixel and the original pixels it averages at the same millimetres. Labels are in image mm, so they
do not depend on the resolution; metrics use S_orig and orig_size.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

import cv2
import h5py
import numpy as np

from ultrasodm.core import geometry
from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path
from ultrasodm.data import io
from ultrasodm.data.validate import validated_refs

SCAN_FIELDS = ("frames", "tforms", "global", "local", "local_params", "landmarks", "events")


# --------------------------------------------------------------------------- pure functions
def resize_frames(frames: np.ndarray, image_size: Sequence[int]) -> np.ndarray:
    """uint8 (N, H, W) -> uint8 (N, h, w) with cv2.INTER_AREA (pixel averaging, no aliasing)."""
    h, w = int(image_size[0]), int(image_size[1])
    if frames.shape[1:] == (h, w):
        return frames.copy()
    out = np.empty((len(frames), h, w), dtype=np.uint8)
    for k, frame in enumerate(frames):
        out[k] = cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)  # cv2 takes (width, height)
    return out


def model_scaling(S: np.ndarray, orig_size: Sequence[int], image_size: Sequence[int]) -> np.ndarray:
    """``S_model`` (4, 4): model pixel (x', y', 0, 1) -> image mm (see module docstring)."""
    (H, W), (h, w) = orig_size, image_size
    rx, ry = W / w, H / h
    A = np.array([[rx, 0, 0, (1 - rx) / 2], [0, ry, 0, (1 - ry) / 2], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=np.float64)
    return np.asarray(S, dtype=np.float64) @ A


def scan_labels(tforms: np.ndarray, C: np.ndarray) -> dict[str, np.ndarray]:
    """``global`` (N, 4, 4), ``local`` (N-1, 4, 4), ``local_params`` (N-1, 6) of one scan."""
    local = geometry.local_transforms(tforms, C)
    return {
        "global": geometry.global_transforms(tforms, C),
        "local": local,
        "local_params": geometry.matrix_to_params(local),
    }


# --------------------------------------------------------------------------- writing
def write_cache(
    path,
    scans: Iterable[Mapping],
    *,
    S_orig: np.ndarray,
    C: np.ndarray,
    orig_size: Sequence[int],
    image_size: Sequence[int] | None = None,
    split: str = "train",
    dataset: str = "synthetic-tusrec",
) -> int:
    """Write a cache file; returns the number of scans written.

    Each item of ``scans`` (consumed one at a time, so a split never has to fit in memory) is a
    mapping with ``key``, ``subject``, ``scan``, ``frames`` uint8 (N, h, w) already at model
    resolution, ``tforms`` (N, 4, 4), and optionally ``landmarks`` (L, 3) in original pixels and
    ``events`` (N,). Labels are computed here from ``tforms`` and ``C``. ``image_size`` defaults
    to the first scan's frame size; tests of other stages make tiny caches with this function.
    """
    S_orig = np.asarray(S_orig, dtype=np.float64)
    C = np.asarray(C, dtype=np.float64)
    n = 0
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            group = f.create_group("scans")
            for item in scans:
                frames = np.asarray(item["frames"])
                tforms = np.asarray(item["tforms"], dtype=np.float64)
                if image_size is None:
                    image_size = frames.shape[1:]
                if frames.dtype != np.uint8 or frames.shape[1:] != tuple(image_size):
                    raise ValueError(
                        f"{item['key']}: frames must be uint8 [N,{image_size[0]},{image_size[1]}], "
                        f"got {frames.dtype} {list(frames.shape)}"
                    )
                if len(tforms) != len(frames) or len(frames) < 2:
                    raise ValueError(f"{item['key']}: need >= 2 frames and one pose per frame")
                g = group.create_group(item["key"])
                g.attrs.update(subject=str(item["subject"]), scan=str(item["scan"]), n_frames=len(frames))
                g.create_dataset("frames", data=frames, chunks=(1, *frames.shape[1:]), track_times=False)
                g.create_dataset("tforms", data=tforms, track_times=False)
                for name, value in scan_labels(tforms, C).items():
                    g.create_dataset(name, data=value, track_times=False)
                if item.get("landmarks") is not None:
                    g.create_dataset("landmarks", data=np.asarray(item["landmarks"], dtype=np.int64), track_times=False)
                if item.get("events") is not None:
                    g.create_dataset("events", data=np.asarray(item["events"], dtype=np.uint8), track_times=False)
                n += 1
            if image_size is None:
                raise ValueError(f"{path}: no scans to write")
            f.attrs.update(
                image_size=np.asarray(image_size, dtype=np.int64),
                orig_size=np.asarray(orig_size, dtype=np.int64),
                S_orig=S_orig,
                S_model=model_scaling(S_orig, orig_size, image_size),
                C=C,
                split=split,
                dataset=dataset,
            )
    return n


def preprocess_split(
    report_path, split_path, split: str, out_path, image_size: Sequence[int], dataset: str = "synthetic-tusrec"
) -> int:
    """Workflow entry point: cache every valid scan (validation report) of the split's subjects
    (split.json), resized to ``image_size`` (h, w). Returns the number of scans."""
    report = json.loads(Path(report_path).read_text())
    splits = json.loads(Path(split_path).read_text())
    if split not in splits:
        raise DataError(f"{split_path}: no split named '{split}'")
    subjects = set(splits[split])
    refs = [ref for ref in validated_refs(report) if ref.subject in subjects]
    if not refs:
        raise DataError(f"{report_path}: no valid scans for the {split} subjects {sorted(subjects)}")
    S, C = io.read_calib(report["calib"] or io.calib_path(report["root"]))
    orig_size = tuple(report["image_size"])

    def items() -> Iterator[dict]:
        for ref in refs:
            scan = io.load_scan(ref)
            if scan.frames.shape[1:] != orig_size:
                raise DataError(f"{ref.frames_path}: frames are {scan.frames.shape[1:]}, the report says {orig_size}")
            yield {
                "key": ref.key,
                "subject": ref.subject,
                "scan": ref.scan,
                "frames": resize_frames(scan.frames, image_size),
                "tforms": scan.tforms,
                "landmarks": scan.landmarks,
                "events": scan.events,
            }

    return write_cache(
        out_path,
        items(),
        S_orig=S,
        C=C,
        orig_size=orig_size,
        image_size=tuple(image_size),
        split=split,
        dataset=dataset,
    )


# --------------------------------------------------------------------------- reading
class Cache:
    """An open cache file: attributes as numpy/str, scans by key (sorted), context manager.

    ``cache[key]`` -> dict with ``key``, ``subject``, ``scan``, ``n_frames`` and the datasets in
    ``fields`` (default all present; absent optional ones are None).
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise DataError(f"{self.path}: cache file not found")
        try:
            self.file = h5py.File(self.path, "r")
        except OSError as exc:
            raise DataError(f"{self.path}: cannot open cache ({exc})") from None
        a = self.file.attrs
        missing = [k for k in ("image_size", "orig_size", "S_orig", "S_model", "C", "split", "dataset") if k not in a]
        if missing or "scans" not in self.file:
            self.file.close()
            raise DataError(f"{self.path}: not a preprocess cache (missing {', '.join(missing) or '/scans'})")
        self.image_size = tuple(int(v) for v in a["image_size"])  # (h, w)
        self.orig_size = tuple(int(v) for v in a["orig_size"])  # (H, W)
        self.S_orig = np.asarray(a["S_orig"], dtype=np.float64)
        self.S_model = np.asarray(a["S_model"], dtype=np.float64)
        self.C = np.asarray(a["C"], dtype=np.float64)
        self.split = str(a["split"])
        self.dataset = str(a["dataset"])
        self.keys = sorted(self.file["scans"].keys())

    def __len__(self) -> int:
        return len(self.keys)

    def __contains__(self, key) -> bool:
        return key in self.keys

    def __getitem__(self, key: str) -> dict:
        return self.read(key)

    def read(self, key: str, fields: Sequence[str] | None = None) -> dict:
        if key not in self.file["scans"]:
            raise DataError(f"{self.path}: no scan '{key}'")
        g = self.file["scans"][key]
        out = {
            "key": key,
            "subject": str(g.attrs["subject"]),
            "scan": str(g.attrs["scan"]),
            "n_frames": int(g.attrs["n_frames"]),
        }
        for name in fields or SCAN_FIELDS:
            if name not in SCAN_FIELDS:
                raise ValueError(f"unknown cache field {name!r}; known: {SCAN_FIELDS}")
            out[name] = g[name][()] if name in g else None
        return out

    def dataset_of(self, key: str, name: str) -> h5py.Dataset:
        """The h5py dataset itself, for slicing without reading the whole scan (training clips)."""
        return self.file["scans"][key][name]

    def __iter__(self) -> Iterator[dict]:
        for key in self.keys:
            yield self.read(key)

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> "Cache":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_cache(path) -> Cache:
    """Open a preprocess cache (use as a context manager)."""
    return Cache(path)


def iter_cache_scans(path, fields: Sequence[str] | None = None) -> Iterator[dict]:
    """Yield one dict per scan (sorted by key); ``fields`` limits which datasets are read."""
    with open_cache(path) as cache:
        for key in cache.keys:
            yield cache.read(key, fields)
