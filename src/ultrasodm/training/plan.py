"""What the rules of the models stage (rules/models.smk) read from the config: their input
functions and parameters, named and tested here so that the rule file holds rules only.

``ModelsPlan(config, tracking_marker)`` is built once by the rule file; its methods taking
``wildcards`` are Snakemake input / params functions.
"""

from __future__ import annotations

from typing import Any, Mapping

from ultrasodm.models.variants import training_entry, variant_inputs

MODEL = "results/models/{variant}/seed{seed}/model.pt"
TRAIN_STATS = "results/models/{variant}/seed{seed}/train_stats.json"
PREDICTIONS = "results/predictions/{variant}/seed{seed}/{split}.h5"
PER_SCAN = "results/metrics/{variant}/seed{seed}/{split}_per_scan.csv"
SUMMARY = "results/metrics/{variant}/seed{seed}/{split}_summary.json"
# The splits every (variant, seed) is predicted and scored on: validation (seed selection, HITL
# calibration) and test (the tables).
EVAL_SPLITS = ("val", "test")


def predict_window(cfg: Mapping[str, Any]) -> int:
    """The sliding window of prediction: training.predict.window, else the curriculum's last length."""
    training = cfg["training"]
    return int(training["predict"].get("window") or training["curriculum"]["end"])


class ModelsPlan:
    """Inputs and params of ``train_model`` and ``evaluate_model``."""

    splits = EVAL_SPLITS

    def __init__(self, cfg: Mapping[str, Any], tracking_marker: Any):
        self.cfg = cfg
        self.tracking_marker = tracking_marker

    def train_inputs(self, wildcards) -> dict:
        """The train and validation files the variant reads, and the MLflow marker."""
        v = wildcards.variant
        return {
            **variant_inputs(self.cfg, v, "train"),
            **variant_inputs(self.cfg, v, "val"),
            "tracking": self.tracking_marker,
        }

    def evaluate_inputs(self, wildcards) -> dict:
        """The model and, for every split of EVAL_SPLITS, the files the variant reads."""
        files: dict[str, Any] = {"model": MODEL.format(variant=wildcards.variant, seed=wildcards.seed)}
        for split in EVAL_SPLITS:
            files.update(variant_inputs(self.cfg, wildcards.variant, split))
        files["tracking"] = self.tracking_marker
        return files

    def variant_entry(self, wildcards) -> dict:
        """The variant's config entry without its display keys (a param: changing it retrains that
        variant only; relabelling or recolouring it does not)."""
        return training_entry(self.cfg, wildcards.variant)

    def weighting(self, wildcards) -> dict | None:
        """uncertainty.weighting for the variants trained with it, else None."""
        if training_entry(self.cfg, wildcards.variant).get("uncertainty_weighting"):
            return self.cfg["uncertainty"]["weighting"]
        return None

    @property
    def training(self) -> dict:
        """What a trained model depends on in ``training`` (not how it is later predicted)."""
        return {k: v for k, v in self.cfg["training"].items() if k != "predict"}

    @property
    def window(self) -> int:
        return predict_window(self.cfg)

    @staticmethod
    def evaluate_outputs() -> dict[str, str]:
        """Named outputs of ``evaluate_model``: ``{split}_predictions``, ``{split}_table``, ``{split}_summary``."""
        out = {}
        for split in EVAL_SPLITS:
            out[f"{split}_predictions"] = PREDICTIONS.replace("{split}", split)
            out[f"{split}_table"] = PER_SCAN.replace("{split}", split)
            out[f"{split}_summary"] = SUMMARY.replace("{split}", split)
        return out
