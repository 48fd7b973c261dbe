"""What the rules of the apply stage (rules/apply.smk) read from the config: input functions,
outputs and params, named and tested here so that the rule file holds rules only.

The stage applies each variant once, to one held-out split (``apply.split``), so its one job per
variant has a single wildcard, ``variant``; the split is part of the paths.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from ultrasodm.models.variants import needs_priors, variant_seeds, variant_spec, variants_with_stage
from ultrasodm.submission.layout import EXPORT_DIR, PREDICTIONS_FILE, SUMMARY_FILE
from ultrasodm.uncertainty.plan import ACQUISITION_CLASSIFIER, ERROR_MODEL, acquisition_enabled, error_model_enabled

BEST_SEED = "results/apply/{variant}/best_seed.json"
APPLY_DIR = "results/apply/{{variant}}/{split}"


class ApplyPlan:
    """Inputs, outputs and params of ``apply_best_model`` and ``tabulate_apply_scores``."""

    def __init__(self, cfg: Mapping[str, Any], hitl_seeds: Sequence[str], data_root: str, tracking_marker: Any):
        self.cfg = cfg
        self.apply = cfg["apply"]
        self.split = self.apply["split"]
        self.hitl_seeds = [str(s) for s in hitl_seeds]
        self.data_root = data_root
        self.tracking_marker = tracking_marker
        self.dir = APPLY_DIR.format(split=self.split)  # keeps {variant}

    def uses_uncertainty(self, variant: str) -> bool:
        """MC-dropout sigma^2 and gate levels: apply.uncertainty on and the variant's stages name uncertainty."""
        return bool(self.apply["uncertainty"]) and variant in variants_with_stage(self.cfg, "uncertainty")

    def variant_seeds(self, variant: str) -> list[str]:
        """The seeds the best one is picked from: the HITL seeds for a gated variant (their gate
        thresholds exist), else the variant's training seeds."""
        if self.uses_uncertainty(variant):
            return list(self.hitl_seeds)
        return [str(s) for s in variant_seeds(self.cfg, variant)]

    def seeds(self, wildcards) -> list[str]:
        """``variant_seeds`` of the job's variant (a params function)."""
        return self.variant_seeds(wildcards.variant)

    def inputs(self, wildcards) -> dict:
        """Validation summaries and models of every seed (the job picks one), the split and
        validation report, the raw data root, the encoder for variants with priors, and, when the
        variant gets the uncertainty layer, every seed's gate thresholds (the chosen estimator's and
        MC dropout's), the acquisition classifier and the error model when the pipeline fits them,
        and every seed's trajectory intervals."""
        v = wildcards.variant
        seeds = self.variant_seeds(v)
        files: dict[str, Any] = {
            "summaries": [f"results/metrics/{v}/seed{s}/val_summary.json" for s in seeds],
            "models": [f"results/models/{v}/seed{s}/model.pt" for s in seeds],
            "split": "results/splits/split.json",
            "report": "results/validation/report.json",
            "root": self.data_root,
            "tracking": self.tracking_marker,
        }
        if needs_priors(variant_spec(self.cfg, v)):
            files["encoder"] = "results/contrastive/encoder.pt"
        if self.uses_uncertainty(v):
            # the gate's chosen estimator where it applies here (MC dropout, the acquisition
            # classifier), else MC dropout's thresholds (submission.apply.gate_calibration)
            files["calibrations"] = [f"results/uncertainty/{v}/seed{s}/thresholds.json" for s in seeds]
            files["mc_calibrations"] = [f"results/uncertainty/{v}/seed{s}/thresholds_mc_dropout.json" for s in seeds]
            if acquisition_enabled(self.cfg):
                files["acquisition"] = ACQUISITION_CLASSIFIER.format(variant=v)
            if error_model_enabled(self.cfg):  # the error model's gate, and each seed's intervals
                files["error_model"] = ERROR_MODEL.format(variant=v)
            files["intervals"] = [f"results/uncertainty/{v}/seed{s}/intervals.json" for s in seeds]
        return files

    def outputs(self, directory=None) -> dict:
        """Named outputs of ``apply_best_model``; the export folder only when ``apply.keep_exports``
        (``directory``: Snakemake's directory() flag, given by the rule file)."""
        out = {
            "best": BEST_SEED,
            "predictions": f"{self.dir}/{PREDICTIONS_FILE}",
            "summary": f"{self.dir}/{SUMMARY_FILE}",
            "table": f"{self.dir}/scores.csv",
            "scores": f"{self.dir}/scores.json",
        }
        if self.apply["keep_exports"]:
            path = f"{self.dir}/{EXPORT_DIR}"
            out["export"] = directory(path) if directory else path
        return out

    def final_outputs(self, variants: Sequence[str]) -> list[str]:
        """What ``rule all`` builds of this stage, per variant."""
        names = (SUMMARY_FILE, "scores.csv", "scores.json")
        return [f"{self.dir.format(variant=v)}/{n}" for v in variants for n in names]

    def scores(self, variants: Sequence[str]) -> list[str]:
        return [f"{self.dir.format(variant=v)}/scores.json" for v in variants]
