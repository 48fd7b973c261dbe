"""What the HITL rules (rules/hitl.smk, and the HITL figures of rules/report.smk) read from the
config: input functions and the runs they draw, named and tested here so that the rule files hold
rules only. ``HitlPlan(config, seeds, data_root, tracking_marker)`` is built once by the rule
file; its methods taking ``wildcards`` are Snakemake input functions."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from ultrasodm.core.errors import ConfigError
from ultrasodm.models.variants import needs_priors, variant_inputs, variant_spec, variants_with_stage
from ultrasodm.uncertainty.plan import ACQUISITION_CLASSIFIER, ERROR_MODEL, acquisition_enabled, error_model_enabled

MODEL = "results/models/{variant}/seed{seed}/model.pt"
UNCERTAINTY_DIR = "results/uncertainty/{variant}/seed{seed}"
# The splits predicted with MC-dropout: validation (calibration of tau1, tau2) and test (evaluation).
MC_SPLITS = ("val", "test")


def hitl_variants(cfg: Mapping[str, Any]) -> list[str]:
    """The configured variants that get the uncertainty layer (``stages: [uncertainty]``), in row order."""
    return variants_with_stage(cfg, "uncertainty")


def is_synthetic(cfg: Mapping[str, Any]) -> bool:
    """Prompts and reacquisition need the simulator's events and phantoms."""
    return cfg["data"]["source"] == "synthetic"


class HitlPlan:
    """Inputs of the HITL jobs; ``variants`` / ``synthetic`` decide which of them exist."""

    splits = MC_SPLITS

    def __init__(self, cfg: Mapping[str, Any], seeds: Sequence[str], data_root: str, tracking_marker: Any):
        self.cfg = cfg
        self.seeds = [str(s) for s in seeds]
        self.data_root = data_root
        self.tracking_marker = tracking_marker
        self.variants = hitl_variants(cfg)
        self.synthetic = is_synthetic(cfg)
        # the acquisition estimator needs the simulator's event codes of the train split
        self.acquisition = acquisition_enabled(cfg)
        # the label-free error model reads the frame diagnostics of the MC splits
        self.error_model = error_model_enabled(cfg)
        # the learned prompts name the cause stage of the acquisition estimator's file
        self.learned_prompts = cfg["hitl"]["prompts"]["generator"] == "learned"
        if self.synthetic and self.variants and self.learned_prompts and not self.acquisition:
            raise ConfigError(
                "hitl.prompts.generator: 'learned' needs the acquisition estimator among "
                "uncertainty.estimators.candidates (or set it to 'rules')"
            )

    # ---- the example run drawn in the saliency and safety-loop figures
    @property
    def example_run(self) -> tuple[str, str] | None:
        """(variant, seed) of the figures: the first HITL variant's first seed."""
        return (self.variants[0], self.seeds[0]) if self.variants and self.seeds else None

    def split_files(self, variant: str, split: str) -> dict[str, str]:
        """That split's cache / flow / embedding / group files, as the variant reads them."""
        return variant_inputs(self.cfg, variant, split)

    def predict_inputs(self, wildcards) -> dict:
        """Rule ``predict_uncertainty``: the model and every MC split's files the variant reads."""
        files: dict[str, Any] = {"model": MODEL.format(variant=wildcards.variant, seed=wildcards.seed)}
        for split in MC_SPLITS:
            files.update(self.split_files(wildcards.variant, split))
        return files

    @staticmethod
    def predict_outputs() -> dict[str, str]:
        return {f"{split}_pred": f"{UNCERTAINTY_DIR}/{split}.h5" for split in MC_SPLITS}

    def seed_paths(self, variant: str, name: str) -> list[str]:
        """``UNCERTAINTY_DIR/name`` of every seed of ``variant`` (which may be ``{variant}``)."""
        return [f"{UNCERTAINTY_DIR.format(variant=variant, seed=s)}/{name}" for s in self.seeds]

    def calibrate_inputs(self, wildcards) -> dict:
        """Rule ``calibrate_uncertainty`` (one job per variant): every seed's MC predictions of the
        MC splits (the seed ensemble needs them all), the splits' caches (ground truth), the MLflow marker."""
        v = wildcards.variant
        files: dict[str, Any] = {f"{split}_preds": self.seed_paths(v, f"{split}.h5") for split in MC_SPLITS}
        files.update({f"{split}_cache": f"results/cache/{split}.h5" for split in MC_SPLITS})
        if self.acquisition or self.error_model:  # the frame diagnostics of the MC splits
            files.update({f"{split}_flow": f"results/flow/{split}.h5" for split in MC_SPLITS})
        if self.acquisition:  # its classifier: fitted on the train split's diagnostics, scores val / test
            files["train_cache"] = "results/cache/train.h5"
            files["train_flow"] = "results/flow/train.h5"
        files["tracking"] = self.tracking_marker
        return files

    def calibrate_outputs(self) -> dict[str, Any]:
        """Named outputs of ``calibrate_uncertainty``, ``{variant}`` kept: the estimator comparison
        and, per seed (lists in ``self.seeds`` order), its gate files, the thresholds of the gate's
        estimator and of MC dropout, the test report and the per-frame test table; with the
        acquisition estimator its fitted classifier (what the streaming safety loop scores with), with
        the error model its fitted regressor."""
        v = "{variant}"
        extra = {"acquisition": ACQUISITION_CLASSIFIER.format(variant=v)} if self.acquisition else {}
        if self.error_model:
            extra["error_model"] = ERROR_MODEL.format(variant=v)
        return {
            "estimators": f"results/uncertainty/{v}/estimators.json",
            **{f"{split}_gates": self.seed_paths(v, f"gate_{split}.h5") for split in MC_SPLITS},
            "thresholds": self.seed_paths(v, "thresholds.json"),
            "mc_thresholds": self.seed_paths(v, "thresholds_mc_dropout.json"),
            "prompt_thresholds": self.seed_paths(v, "prompt_thresholds.json"),
            "intervals": self.seed_paths(v, "intervals.json"),
            "scan_intervals": self.seed_paths(v, "test_scan_intervals.csv"),
            "reports": self.seed_paths(v, "test_report.json"),
            "frames": self.seed_paths(v, "test_frames.csv"),
            **extra,
        }

    def example_frames(self) -> str | None:
        """The example run's per-frame table: with the gated prompts on the synthetic data; the
        calibration's levels otherwise."""
        if self.example_run is None:
            return None
        variant, seed = self.example_run
        if self.synthetic:
            return f"results/hitl/prompts/{variant}/seed{seed}/test_frames.csv"
        return f"{UNCERTAINTY_DIR.format(variant=variant, seed=seed)}/test_frames.csv"

    def saliency_inputs(self, wildcards=None) -> dict[str, str]:
        """One example figure: the example run's model, its test files and per-frame table."""
        if self.example_run is None:
            return {}
        variant, seed = self.example_run
        return {
            "model": MODEL.format(variant=variant, seed=seed),
            "frames": self.example_frames(),
            **self.split_files(variant, "test"),
        }

    def safety_loop_inputs(self, wildcards=None) -> dict[str, str]:
        """The saliency example's inputs and the run's gate thresholds."""
        if self.example_run is None:
            return {}
        variant, seed = self.example_run
        return {
            **self.saliency_inputs(),
            "thresholds": f"{UNCERTAINTY_DIR.format(variant=variant, seed=seed)}/thresholds.json",
        }

    def prompt_inputs(self, wildcards) -> dict:
        """Rule ``evaluate_prompts``: the gate's test file and the prompts' thresholds
        (``hitl.uncertainty_jobs.prompt_gate``), the test cache and flow and, for the learned prompts, the
        acquisition file (its cause stage)."""
        v, s = wildcards.variant, wildcards.seed
        files = {
            "test_pred": f"{UNCERTAINTY_DIR.format(variant=v, seed=s)}/gate_test.h5",
            "test_cache": "results/cache/test.h5",
            "test_flow": "results/flow/test.h5",
            "thresholds": f"{UNCERTAINTY_DIR.format(variant=v, seed=s)}/prompt_thresholds.json",
            "tracking": self.tracking_marker,
        }
        if self.learned_prompts:
            files["classifier"] = ACQUISITION_CLASSIFIER.format(variant=v)
        return files

    def reacquire_inputs(self, wildcards) -> dict:
        v, s = wildcards.variant, wildcards.seed
        files = {
            "model": MODEL.format(variant=v, seed=s),
            "thresholds": f"{UNCERTAINTY_DIR.format(variant=v, seed=s)}/thresholds.json",
            # the calibrated gate's levels of the chosen estimator: which frames are critical
            "frames": f"{UNCERTAINTY_DIR.format(variant=v, seed=s)}/test_frames.csv",
            "test_cache": "results/cache/test.h5",
            "root": self.data_root,
            "tracking": self.tracking_marker,
        }
        if needs_priors(variant_spec(self.cfg, v)):
            files["encoder"] = "results/contrastive/encoder.pt"
        if self.acquisition:  # scores the re-rendered scans when the acquisition estimator gates
            files["classifier"] = ACQUISITION_CLASSIFIER.format(variant=v)
        if self.error_model:  # ... or the error model
            files["error_model"] = ERROR_MODEL.format(variant=v)
        return files

    def runs(self, pattern: str) -> list[str]:
        """``pattern`` (with {variant}, {seed}) for every HITL variant and seed, variant-major."""
        return [pattern.format(variant=v, seed=s) for v in self.variants for s in self.seeds]

    def per_variant(self, pattern: str) -> list[str]:
        """``pattern`` (with {variant}) for every HITL variant."""
        return [pattern.format(variant=v) for v in self.variants]
