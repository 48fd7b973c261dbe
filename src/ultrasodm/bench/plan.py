"""What the performance rules (rules/performance.smk) read from the config: pure functions of the
validated config, here rather than in the rule file so that they are tested and the rule file holds
rules only."""

from __future__ import annotations

from typing import Any, Iterable, Mapping

from ultrasodm.models.variants import full_variant, needs_flow, needs_priors, variant_spec, variants_with_stage
from ultrasodm.training.plan import predict_window

LENGTHS = [64, 128, 256, 512, 1024, 2048, 4096]


def scaling_settings(cfg: Mapping[str, Any], variant: str | None = None) -> dict:
    """Sequence lengths 64 ... 4096; width and depth of ``variant``'s Mamba (default: the variant
    with ``role: full``; the transformer gets the same) from its resolved spec when that variant is
    configured, else the ScalingSettings defaults."""
    variant = variant if variant is not None else full_variant(cfg)
    perf = cfg.get("performance") or {}
    settings: dict[str, Any] = {
        "lengths": list(perf.get("scaling_lengths") or LENGTHS),
        "repeats": int(perf.get("scaling_repeats", 3)),
        "seed": int(cfg.get("seed", 0)),
    }
    if variant in (cfg.get("variants") or {}):
        arch = variant_spec(cfg, variant)["architecture"]
        settings.update(
            d_model=arch["dim"],
            n_layers=arch["mamba"]["n_layers"],
            d_state=arch["mamba"]["d_state"],
            expand_factor=arch["mamba"]["expand"],
            n_heads=arch["heads"],
        )
    return settings


def streaming_inputs(cfg: Mapping[str, Any], variant: str, seed: str) -> dict[str, str]:
    """The model of ``variant`` (one seed), the test split files it reads (as predict_scans has
    them), its frame encoder (the per-frame embedding is timed) and its gate thresholds when the
    variant has the uncertainty layer."""
    spec = variant_spec(cfg, variant)
    files = {"model": f"results/models/{variant}/seed{seed}/model.pt", "cache": "results/cache/test.h5"}
    if needs_flow(spec):
        files["flow"] = "results/flow/test.h5"
    if needs_priors(spec):
        files["embedding"] = "results/embeddings/test.h5"
        files["group"] = "results/groups/test.h5"
        files["encoder"] = "results/contrastive/encoder.pt"
    if variant in variants_with_stage(cfg, "uncertainty"):
        # the streaming predictor computes MC-dropout sigma^2: its thresholds, whatever feeds the HITL gate
        files["thresholds"] = f"results/uncertainty/{variant}/seed{seed}/thresholds_mc_dropout.json"
    return files


def estimator_inputs(cfg: Mapping[str, Any], variant: str, seeds: list[str]) -> dict[str, Any]:
    """The models of every seed of ``variant`` and the test split files it reads (the estimator
    benchmark times the ensemble over all of them)."""
    spec = variant_spec(cfg, variant)
    files: dict[str, Any] = {
        "models": [f"results/models/{variant}/seed{s}/model.pt" for s in seeds],
        "cache": "results/cache/test.h5",
    }
    if needs_flow(spec):
        files["flow"] = "results/flow/test.h5"
    if needs_priors(spec):
        files["embedding"] = "results/embeddings/test.h5"
        files["group"] = "results/groups/test.h5"
    return files


def estimator_settings(cfg: Mapping[str, Any]) -> dict:
    """Settings of the estimator benchmark: candidates, K, MC seed, window, frames timed."""
    unc = cfg["uncertainty"]
    return {
        "candidates": list(unc["estimators"]["candidates"]),
        "k": int(unc["k"]),
        "seed": int(unc["seed"]),
        "window": int(predict_window(cfg)),
        "max_frames": int((cfg.get("performance") or {}).get("estimator_max_frames", 60)),
    }


def streaming_variants(cfg: Mapping[str, Any]) -> list[str]:
    """The configured variants with ``stages: [streaming]``, in row order."""
    return variants_with_stage(cfg, "streaming")


def streaming_settings(cfg: Mapping[str, Any]) -> dict:
    """StreamingSettings of the rule: K, seed and passes per call of ``uncertainty``, the window of
    predict_scans, the flow settings of the pipeline, the engines of ``performance``."""
    unc = cfg["uncertainty"]
    perf = cfg.get("performance") or {}
    return {
        "k": int(unc["k"]),
        "seed": int(unc["seed"]),
        "passes_per_call": unc.get("passes_per_call"),
        "window": int(predict_window(cfg)),
        "max_frames": int(perf.get("streaming_max_frames", 200)),
        "acquisition_fps": 20.0,
        "goal_factor": 2.0,
        "flow": dict(cfg.get("flow") or {}),
        "engine": str(perf.get("streaming_engine", "onnxruntime")),
        "compare_engines": list(perf.get("streaming_compare_engines", ["torch"])),
    }


def benchmark_patterns(rules: Iterable) -> dict[str, str]:
    """rule name -> its ``benchmark:`` pattern, for every rule (``workflow.rules``) that has one."""
    return {r.name: str(r.benchmark) for r in rules if getattr(r, "benchmark", None)}


def runtime_inputs(final_targets: Iterable[str], own_outputs: Iterable[str]) -> list[str]:
    """The inputs of collect_benchmarks: every final output but its own, so that it runs after every
    benchmarked job. (So no final output may be made from the runtime table: Snakemake would stop
    with a cyclic-dependency error, never silently.)"""
    own = set(own_outputs)
    return [p for p in final_targets if p not in own]


MACHINE_SPEED = "benchmarks/performance/machine_speed.json"


class BenchPlan:
    """The performance rules' input and params functions (methods taking ``wildcards``), over the
    module functions above. ``final_targets``: the workflow's registry of ``rule all``'s products
    (read when the DAG is built, after every rule file registered its own); ``workflow``: the
    Snakemake workflow (its rules' ``benchmark:`` patterns)."""

    def __init__(self, cfg: Mapping[str, Any], seeds, final_targets, runtime_outputs: Iterable[str], workflow):
        self.cfg = cfg
        self.seeds = [str(s) for s in seeds]
        self.seed = self.seeds[0] if self.seeds else "0"
        self.final_targets = final_targets
        self.runtime_outputs = list(runtime_outputs)
        self.workflow = workflow
        self.streaming_variants = streaming_variants(cfg)

    def streaming_inputs(self, wildcards) -> dict[str, str]:
        """The streamed variant's first seed (``streaming_inputs``)."""
        return streaming_inputs(self.cfg, wildcards.variant, self.seed)

    def estimator_inputs(self, wildcards) -> dict[str, Any]:
        """Every seed's model of the HITL variant and its test files (``estimator_inputs``)."""
        return estimator_inputs(self.cfg, wildcards.variant, self.seeds)

    def runtime_inputs(self, wildcards) -> dict[str, Any]:
        """The machine-speed reference and every other final output (``runtime_inputs``)."""
        return {"speed": MACHINE_SPEED, "finals": runtime_inputs(self.final_targets(), self.runtime_outputs)}

    def benchmark_patterns(self, wildcards) -> dict[str, str]:
        return benchmark_patterns(self.workflow.rules)
