"""Export predicted trajectories in the TUS-REC submission form: four dense displacement fields.

The challenge's ``predict_ddfs`` returns, per scan, four float32 arrays in millimetres
(tusrec_format.md, "Labels"; pixels 1-based, row by row, frame 0 skipped):

    GP  [N-1, 3, H*W]  global DDF of every pixel, T_{0<-i} S p - S p,      i = 1..N-1
    GL  [3, L]         global DDF of the scan's landmarks
    LP  [N-1, 3, H*W]  local DDF of every pixel,  T_{i-1<-i} S p - S p,    i = 1..N-1
    LL  [3, L]         local DDF of the landmarks

always at the ORIGINAL image size (H, W) with the ORIGINAL pixel -> mm matrix S (a model working
at a lower resolution still exports full-size fields: the transforms are in image mm, so nothing
depends on the model resolution).

File layout written here (the challenge keeps the arrays in memory; on disk we mirror its names),
one HDF5 file per scan, ``<out_dir>/<key>.h5`` with ``key = sub%03d__<scan>``::

    /GP  float32 [N-1, 3, H*W]   chunks of one frame (3 x H*W)
    /GL  float32 [3, L]          (3, 0) when the scan has no landmarks
    /LP  float32 [N-1, 3, H*W]   chunks of one frame
    /LL  float32 [3, L]
    / attrs: format "tusrec-ddf", key, n_frames N, image_size (H, W), S [4,4] (the S used),
             units "mm", chunk_frames

The pixel fields are preallocated and filled ``chunk_frames`` frames at a time from
``ultrasodm.metrics.ddf_chunks``, so a 1600-frame 480 x 640 scan (5.9 GB per field) never sits in
memory; the metrics use the same generator, so what is exported is exactly what is scored.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np

from ultrasodm.core.errors import DataError
from ultrasodm.core.geometry import global_to_local
from ultrasodm.core.utils import atomic_path
from ultrasodm.data import io
from ultrasodm.metrics import DEFAULT_CHUNK_FRAMES, ddf_chunks, landmark_ddf
from ultrasodm.metrics._inputs import as_image_size, as_scale, as_transforms
from ultrasodm.metrics.evaluation import read_predictions
from ultrasodm.submission.layout import PREDICTIONS_FILE

EXPORT_FORMAT = "tusrec-ddf"
PIXEL_FIELDS = ("GP", "LP")
LANDMARK_FIELDS = ("GL", "LL")
FIELDS = ("GP", "GL", "LP", "LL")  # the challenge's order
COMPRESSIONS = ("none", "lzf", "gzip")


def export_path(out_dir: str | os.PathLike, key: str) -> Path:
    """Where the export of scan ``key`` lives: ``<out_dir>/<key>.h5``."""
    return Path(out_dir) / f"{key}.h5"


def _h5_filter(compression: str) -> dict:
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    if compression == "none":
        return {}
    # The byte-shuffle filter groups the float32 exponents together, which is what makes smooth
    # displacement fields compress at all.
    return {"compression": compression, "shuffle": True}


def write_scan_ddfs(
    path: str | os.PathLike,
    global_pred,
    S,
    image_size: Sequence[int],
    landmarks=None,
    *,
    key: str = "",
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    compression: str = "none",
) -> Path:
    """Write the four DDFs of one scan to ``path`` (atomically) from its predicted global
    transforms ``global_pred`` (N, 4, 4) T_{0<-i}, the ORIGINAL ``S`` (4, 4) and ``image_size``
    (H, W), and the scan's landmarks (L, 3) rows (frame from 0, x, y from 1) or None."""
    global_pred = as_transforms(global_pred, f"{key or path}: global_pred", 2)
    S = as_scale(S)
    H, W = as_image_size(image_size)
    local_pred = global_to_local(global_pred)  # (N-1, 4, 4) T_{i-1<-i}
    n_rows, n_pixels = global_pred.shape[0] - 1, H * W
    filters = _h5_filter(compression)
    lm = np.zeros((0, 3), dtype=np.int64) if landmarks is None else np.asarray(landmarks)
    try:
        GL = landmark_ddf(global_pred, S, lm, kind="global", image_size=(H, W))  # (3, L)
        LL = landmark_ddf(local_pred, S, lm, kind="local", image_size=(H, W))  # (3, L)
    except DataError as exc:
        raise DataError(f"{key or path}: {exc}") from None

    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for name, T, kind in (("GP", global_pred, "global"), ("LP", local_pred, "local")):
                ds = f.create_dataset(
                    name, shape=(n_rows, 3, n_pixels), dtype="f4", chunks=(1, 3, n_pixels), track_times=False, **filters
                )
                for rows, block in ddf_chunks(T, S, (H, W), chunk_frames, kind=kind):  # (n, 3, H*W)
                    ds[rows] = block
            f.create_dataset("GL", data=GL, dtype="f4", track_times=False)
            f.create_dataset("LL", data=LL, dtype="f4", track_times=False)
            f.attrs.update(
                format=EXPORT_FORMAT,
                key=key,
                n_frames=n_rows + 1,
                image_size=np.array([H, W], dtype=np.int64),
                S=S,
                units="mm",
                chunk_frames=int(chunk_frames),
            )
    return path


class ScanExport:
    """An open export file (context manager): the four datasets as h5py objects, checked.

    ``export["GP"][rows]`` reads only those frames, so a scorer can walk a huge file in chunks.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise DataError(f"{self.path}: export file not found")
        try:
            self.file = h5py.File(self.path, "r")
        except OSError as exc:
            raise DataError(f"{self.path}: cannot open as HDF5 ({exc})") from None
        try:
            self._check()
        except DataError:
            self.file.close()
            raise

    def _check(self) -> None:
        missing = [n for n in FIELDS if n not in self.file or not isinstance(self.file[n], h5py.Dataset)]
        if missing:
            raise DataError(f"{self.path}: missing dataset(s) {', '.join(missing)} of the TUS-REC export")
        gp, lp = self.file["GP"], self.file["LP"]
        for name in PIXEL_FIELDS:
            shape = self.file[name].shape
            if len(shape) != 3 or shape[1] != 3:
                raise DataError(f"{self.path}: '{name}' must have shape [N-1,3,H*W], found {list(shape)}")
        if gp.shape != lp.shape:
            raise DataError(f"{self.path}: 'GP' is {list(gp.shape)} but 'LP' is {list(lp.shape)}")
        gl, ll = self.file["GL"], self.file["LL"]
        for name in LANDMARK_FIELDS:
            shape = self.file[name].shape
            if len(shape) != 2 or shape[0] != 3:
                raise DataError(f"{self.path}: '{name}' must have shape [3,L], found {list(shape)}")
        if gl.shape != ll.shape:
            raise DataError(f"{self.path}: 'GL' is {list(gl.shape)} but 'LL' is {list(ll.shape)}")

    @property
    def n_ddf_frames(self) -> int:
        return int(self.file["GP"].shape[0])

    @property
    def n_pixels(self) -> int:
        return int(self.file["GP"].shape[2])

    @property
    def n_landmarks(self) -> int:
        return int(self.file["GL"].shape[1])

    def __getitem__(self, name: str) -> h5py.Dataset:
        if name not in FIELDS:
            raise KeyError(name)
        return self.file[name]

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> "ScanExport":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_export(path: str | os.PathLike) -> ScanExport:
    """Open and check one scan's export file (use as a context manager)."""
    return ScanExport(path)


def list_exports(out_dir: str | os.PathLike) -> dict[str, Path]:
    """{scan key: file} of every ``<key>.h5`` in ``out_dir``, sorted by key."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise DataError(f"{out_dir}: export folder not found")
    return {p.stem: p for p in sorted(out_dir.glob("*.h5")) if not p.name.startswith(".")}


# --------------------------------------------------------------------------- a prediction file
def export_predictions(
    pred_file: str | os.PathLike,
    data_root: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    compression: str = "none",
    progress: bool = False,
) -> list[Path]:
    """Export every scan of a prediction file (``/scans/<key>/global_pred``: ``ultrasodm predict``
    or the ``predict_scans`` rule) to ``out_dir/<key>.h5``, at the ORIGINAL image size and S of
    the scan in ``data_root`` (either layout) and with its landmarks. Returns the files written."""
    predictions = read_predictions(pred_file)  # {key: (N, 4, 4)}
    if not predictions:
        raise DataError(f"{pred_file}: no scans")
    refs = {ref.key: ref for ref in io.list_scans(data_root)}
    S, _ = io.read_calib(io.calib_path(data_root))
    keys = sorted(predictions)
    unknown = [k for k in keys if k not in refs]
    if unknown:
        raise DataError(
            f"{pred_file}: scan '{unknown[0]}' is not in {data_root}"
            + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
        )
    if progress:
        # here, not at the top: tqdm loads only for the callers that need it
        from tqdm import tqdm

        keys = tqdm(keys, desc="export", unit="scan", file=sys.stderr)
    written = []
    for key in keys:
        ref = refs[key]
        n, H, W = io.frames_shape(ref)
        T = predictions[key]
        if len(T) != n:
            raise DataError(f"{pred_file}: scan {key} has {len(T)} predicted poses, {ref.frames_path} has {n} frames")
        landmarks = io.read_landmarks(ref.landmarks_path).get(ref.scan) if ref.landmarks_path else None
        written.append(
            write_scan_ddfs(
                export_path(out_dir, key),
                T,
                S,
                (H, W),
                landmarks,
                key=key,
                chunk_frames=chunk_frames,
                compression=compression,
            )
        )
    return written


# --------------------------------------------------------------------------- command line
def add_arguments(parser) -> None:
    parser.add_argument(
        "--pred", required=True, help="prediction file, or the folder of `ultrasodm predict` (its predictions.h5)"
    )
    parser.add_argument("--data", required=True, help="the TUS-REC dataset root the predictions are of")
    parser.add_argument("--out", required=True, help="folder for the export files <key>.h5")
    parser.add_argument("--chunk-frames", type=int, default=DEFAULT_CHUNK_FRAMES, help="frames per DDF chunk")
    parser.add_argument(
        "--compression", default="none", choices=COMPRESSIONS, help="HDF5 filter of GP/LP (gzip/lzf with byte shuffle)"
    )


def main(args) -> int:
    pred = Path(args.pred)
    if pred.is_dir():
        pred = pred / PREDICTIONS_FILE
    written = export_predictions(
        pred, args.data, args.out, chunk_frames=args.chunk_frames, compression=args.compression, progress=True
    )
    print(f"wrote {len(written)} export file(s) to {args.out}", file=sys.stderr)
    return 0
