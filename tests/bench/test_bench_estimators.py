"""The estimator cost benchmark writes one row per available estimator (timings are not asserted)."""

import json

import torch

from testkit.config import tiny_config
from testkit.models import write_tiny_split
from ultrasodm.bench.estimators import benchmark_estimators
from ultrasodm.models import build_model, model_record, variant_spec


def test_benchmark_estimators_times_every_available_estimator(tmp_path):
    cfg = tiny_config(variants={"het": {"components": {"encoder": "cnn", "tokens": "pool"}, "heteroscedastic": True}})
    paths = write_tiny_split(tmp_path, "test", n_scans=1, n_frames=12)
    models = []
    for s in range(2):
        torch.manual_seed(s)
        torch.save(
            model_record(build_model("het", cfg), variant_spec(cfg, "het"), None, window=4), tmp_path / f"m{s}.pt"
        )
        models.append(str(tmp_path / f"m{s}.pt"))
    candidates = ["mc_dropout", "ensemble", "heteroscedastic", "combined"]
    out = benchmark_estimators(
        models,
        {"cache": paths["cache"]},
        tmp_path / "est.json",
        variant="het",
        candidates=candidates,
        k=3,
        max_frames=10,
        warmup_frames=2,
    )
    saved = json.loads((tmp_path / "est.json").read_text())
    assert saved["seeds"] == 2 and [r["estimator"] for r in saved["estimators"]] == candidates
    assert all(r["frames"] == 7 and r["ms_per_frame_p50"] > 0 for r in out["estimators"])  # frames 3..9
    # one seed, no variance head: only the paper's estimator
    plain = tiny_config(variants={"p": {"components": {"encoder": "cnn", "tokens": "pool"}}})
    torch.save(model_record(build_model("p", plain), variant_spec(plain, "p"), None, window=4), tmp_path / "p.pt")
    one = benchmark_estimators(
        [str(tmp_path / "p.pt")],
        {"cache": paths["cache"]},
        tmp_path / "p.json",
        variant="p",
        candidates=candidates,
        k=3,
        max_frames=6,
    )
    assert [r["estimator"] for r in one["estimators"]] == ["mc_dropout"]
