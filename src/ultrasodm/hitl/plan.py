"""What the HITL rules (rules/hitl.smk) read from the config: pure functions of the validated
config, here rather than in the rule file so that they are tested and the rule file holds rules only."""

from __future__ import annotations

from typing import Any, Mapping

from ultrasodm.models.variants import needs_priors, variant_inputs, variant_spec, variants_with_stage


def hitl_variants(cfg: Mapping[str, Any]) -> list[str]:
    """The configured variants that get the uncertainty layer (``stages: [uncertainty]``), in row order."""
    return variants_with_stage(cfg, "uncertainty")


def is_synthetic(cfg: Mapping[str, Any]) -> bool:
    """Prompts and reacquisition need the simulator's events and phantoms."""
    return cfg["data"]["source"] == "synthetic"


def predict_inputs(cfg: Mapping[str, Any], variant: str, seed: str, split: str) -> dict[str, str]:
    return {"model": f"results/models/{variant}/seed{seed}/model.pt", **variant_inputs(cfg, variant, split)}


def saliency_inputs(cfg: Mapping[str, Any], seeds: list[str]) -> dict[str, str]:
    """One example figure: the first HITL variant's first seed, its test files and per-frame table
    (with the gated prompts on the synthetic data; the calibration's levels otherwise)."""
    variants = hitl_variants(cfg)
    if not variants or not seeds:
        return {}
    variant, seed = variants[0], seeds[0]
    frames = (
        f"results/hitl/prompts/{variant}/seed{seed}/test_frames.csv"
        if is_synthetic(cfg)
        else f"results/uncertainty/{variant}/seed{seed}/test_frames.csv"
    )
    return {
        "model": f"results/models/{variant}/seed{seed}/model.pt",
        "frames": frames,
        **variant_inputs(cfg, variant, "test"),
    }


def reacquire_inputs(cfg: Mapping[str, Any], variant: str, seed: str, data_root: str, tracking_marker) -> dict:
    files = {
        "model": f"results/models/{variant}/seed{seed}/model.pt",
        "thresholds": f"results/uncertainty/{variant}/seed{seed}/thresholds.json",
        "test_cache": "results/cache/test.h5",
        "root": data_root,
        "tracking": tracking_marker,
    }
    if needs_priors(variant_spec(cfg, variant)):
        files["encoder"] = "results/contrastive/encoder.pt"
    return files
