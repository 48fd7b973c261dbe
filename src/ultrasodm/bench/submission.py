"""Time, peak memory and file size of exporting and scoring one long full-size scan in the TUS-REC
submission form (``ultrasodm.submission.export.write_scan_ddfs``, ``ultrasodm.submission.score.score_export``).

Each step runs in a fresh Python subprocess so that its peak resident set size (``core.utils.peak_rss_mb``: VmHWM, reset at exec) is
that of the step alone (imports included). The claim checked: a 1600-frame 480 x 640 scan (two
pixel fields of 5.9 GB each) is exported and scored with memory for a few frames only, and the
score of the export equals ``tusrec_metrics`` on the transforms.

``python -m ultrasodm.bench.submission --out benchmarks/export_tusrec.json [--n-frames 1600]``
(needs free disk for the export: about 12 GB uncompressed, 3-4 GB with lzf).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from ultrasodm.bench.child import run_child
from ultrasodm.bench.metrics import synthetic_scan
from ultrasodm.core.utils import peak_rss_mb, write_json
from ultrasodm.metrics import tusrec_metrics
from ultrasodm.submission.export import write_scan_ddfs
from ultrasodm.submission.score import score_export


def _child(step: str, args: dict) -> dict:
    """One step in this process: ``export`` writes the file, ``score`` scores it (and, for the
    check, computes ``tusrec_metrics`` from the transforms after the measured part)."""
    T_gt, T_pred, S, landmarks = synthetic_scan(args["n_frames"], args["image_size"], args["n_landmarks"], args["seed"])
    rss0 = peak_rss_mb()
    wall = time.perf_counter()
    out: dict = {}
    if step == "export":
        write_scan_ddfs(
            args["path"],
            T_pred,
            S,
            args["image_size"],
            landmarks,
            key="benchmark",
            chunk_frames=args["chunk_frames"],
            compression=args["compression"],
        )
    else:
        out["scores"] = score_export(
            args["path"], T_gt, S, args["image_size"], landmarks, chunk_frames=args["chunk_frames"]
        )
    out.update(
        wall_s=time.perf_counter() - wall,
        peak_rss_before_mb=rss0,
        peak_rss_mb=peak_rss_mb(),
    )
    if step == "score":
        direct = tusrec_metrics(T_gt, T_pred, S, args["image_size"], landmarks, chunk_frames=args["chunk_frames"])
        out["max_rel_diff_vs_tusrec_metrics"] = max(
            abs(out["scores"][k] - direct[k]) / max(abs(direct[k]), 1e-12) for k in direct
        )
    return out


def run_benchmark(
    out,
    *,
    n_frames: int = 1600,
    image_size=(480, 640),
    n_landmarks: int = 100,
    chunk_frames: int = 2,
    compression: str = "lzf",
    seed: int = 0,
    workdir=None,
) -> dict:
    """Export then score in two fresh subprocesses (one thread each); write the JSON ``out``."""
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        args = {
            "n_frames": int(n_frames),
            "image_size": [int(v) for v in image_size],
            "n_landmarks": int(n_landmarks),
            "chunk_frames": int(chunk_frames),
            "compression": compression,
            "seed": int(seed),
            "path": str(Path(tmp) / "benchmark.h5"),
        }
        steps = {}
        for step in ("export", "score"):
            steps[step] = run_child("ultrasodm.bench.submission", step, json.dumps(args), threads=1)
        file_mb = os.path.getsize(args["path"]) / 2**20
    H, W = args["image_size"]
    doc = {
        **{k: v for k, v in args.items() if k != "path"},
        "pixel_field_gb_float32": (n_frames - 1) * 3 * H * W * 4 / 1e9,
        "file_mb": file_mb,
        "export": steps["export"],
        "score": steps["score"],
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "threads": 1},
    }
    write_json(out, doc)
    return doc


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="benchmarks/export_tusrec.json")
    p.add_argument("--n-frames", type=int, default=1600)
    p.add_argument("--image-size", type=int, nargs=2, default=[480, 640])
    p.add_argument("--chunk-frames", type=int, default=2)
    p.add_argument("--compression", default="lzf", choices=["none", "lzf", "gzip"])
    p.add_argument("--workdir", default=None, help="folder for the temporary export (needs free disk)")
    p.add_argument("--child", nargs=2, metavar=("STEP", "ARGS"), help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(_child(a.child[0], json.loads(a.child[1]))))
        return 0
    doc = run_benchmark(
        a.out,
        n_frames=a.n_frames,
        image_size=a.image_size,
        chunk_frames=a.chunk_frames,
        compression=a.compression,
        workdir=a.workdir,
    )
    print(
        json.dumps(
            {k: doc[k] for k in ("n_frames", "file_mb")}
            | {
                "export_s": doc["export"]["wall_s"],
                "export_peak_rss_mb": doc["export"]["peak_rss_mb"],
                "score_s": doc["score"]["wall_s"],
                "score_peak_rss_mb": doc["score"]["peak_rss_mb"],
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
