"""Small finished "runs" in the real file formats, for the report tests: a test-split cache, one
prediction file per (variant, seed) (the ground truth plus a seeded drift that grows with a
variant's index, so the variants differ by construction), per-scan metrics and summaries written by
the project's own ``evaluate_predictions``, and training stats with a per-epoch history in the
format ``ultrasodm.training.trainer`` writes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np

from testkit.tinydata import C_TUSREC, H, W, random_tforms, tiny_S
from ultrasodm.core import geometry
from ultrasodm.data.preprocess import open_cache, write_cache
from ultrasodm.metrics.evaluation import evaluate_predictions

SCAN = "LH_Par_L_DtP"


def drift_scale(variant_index: int, seed: int) -> float:
    """How strongly run (variant, seed) drifts: later variants drift less, seeds differ a little."""
    return 1.0 / (1.0 + variant_index) * (1.0 + 0.15 * seed)


def write_fake_runs(
    root, variants: Sequence[str], seeds: Sequence[int], n_scans: int = 3, n_frames: int = 30, seed: int = 0
) -> Path:
    """Write results/{cache,predictions,metrics,models} of finished runs under ``root``."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    scans = [
        {
            "key": f"sub{s:03d}__{SCAN}",
            "subject": f"{s:03d}",
            "scan": SCAN,
            "frames": rng.integers(0, 256, (n_frames, 12, 16), dtype=np.uint8),
            "tforms": random_tforms(rng, n_frames),
            "landmarks": np.column_stack(
                [rng.integers(1, n_frames, 4), rng.integers(1, W + 1, 4), rng.integers(1, H + 1, 4)]
            ),
        }
        for s in range(n_scans)
    ]
    cache = root / "results" / "cache" / "test.h5"
    write_cache(cache, iter(scans), S_orig=tiny_S(), C=C_TUSREC, orig_size=(H, W), split="test")
    with open_cache(cache) as c:
        local = {k: c.read(k, ("local_params",))["local_params"] for k in c.keys}
    for vi, variant in enumerate(variants):
        for s in seeds:
            scale = drift_scale(vi, s)
            pred = root / "results" / "predictions" / variant / f"seed{s}" / "test.h5"
            pred.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(pred, "w") as f:
                for key, lp in local.items():
                    bias = scale * np.array([0.0, 0.0, 0.005, 0.05, 0.02, 0.05])  # rad, mm per frame
                    noise = scale * rng.normal(0, 1, lp.shape) * np.array([0.002] * 3 + [0.03] * 3)
                    f[f"scans/{key}/global_pred"] = geometry.chain_local(geometry.params_to_matrix(lp + bias + noise))
            metrics = root / "results" / "metrics" / variant / f"seed{s}"
            evaluate_predictions(
                pred,
                cache,
                metrics / "test_per_scan.csv",
                metrics / "test_summary.json",
                variant=variant,
                seed=s,
                split="test",
            )
            history = (
                []
                if variant == "linear"
                else [
                    {
                        "epoch": e + 1,
                        "window": 3 + e,
                        "lr": 1e-3,
                        "train_total": float(2.0 * np.exp(-0.5 * e) * (1 + scale) + 0.05 * rng.random()),
                        "val_total": float(2.5 * np.exp(-0.4 * e) * (1 + scale) + 0.05 * rng.random()),
                        "val_point": float(1.0 + scale),
                    }
                    for e in range(3)
                ]
            )
            stats = root / "results" / "models" / variant / f"seed{s}" / "train_stats.json"
            stats.parent.mkdir(parents=True, exist_ok=True)
            stats.write_text(json.dumps({"variant": variant, "seed": s, "history": history}))
    return root
