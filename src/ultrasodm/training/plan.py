"""What the rules of the models stage (rules/models.smk) read from the config: their input
functions and parameters, named and tested here so that the rule file holds rules only.

``ModelsPlan(config, tracking_marker)`` is built once by the rule file; its methods taking
``wildcards`` are Snakemake input / params functions.
"""

from __future__ import annotations

from typing import Any, Mapping

from ultrasodm.core.config_contract import declare
from ultrasodm.core.windows import parse_window
from ultrasodm.models.variants import (
    ABLATION_KEYS,
    DISPLAY_KEYS,
    training_entry,
    variant_inputs,
    variant_order,
    variant_seeds,
    variant_training,
)

MODEL = "results/models/{variant}/seed{seed}/model.pt"
TRAIN_STATS = "results/models/{variant}/seed{seed}/train_stats.json"
PREDICTIONS = "results/predictions/{variant}/seed{seed}/{split}.h5"
PER_SCAN = "results/metrics/{variant}/seed{seed}/{split}_per_scan.csv"
SUMMARY = "results/metrics/{variant}/seed{seed}/{split}_summary.json"
# The splits every (variant, seed) is predicted and scored on: validation (seed selection, HITL
# calibration) and test (the tables).
EVAL_SPLITS = ("val", "test")


def predict_window(cfg: Mapping[str, Any], variant: str | None = None) -> int | str:
    """The sliding window of prediction: training.predict.window, else the curriculum's last length;
    of ``variant``: its own training overrides applied ("scan": one window over the whole scan)."""
    training = cfg["training"] if variant is None else variant_training(cfg, variant)
    return parse_window(training["predict"].get("window") or training["curriculum"]["end"])


def evaluate_key(seed: int | str, split: str, what: str) -> str:
    """Name of one input / output of ``evaluate_model``: ``model_seed{seed}`` (``what="model"``, no
    split) or ``seed{seed}_{split}_{what}`` (what: predictions, table, summary)."""
    return f"model_seed{seed}" if what == "model" else f"seed{seed}_{split}_{what}"


class ModelsPlan:
    """Inputs and params of ``train_model`` (one job per (variant, seed)) and ``evaluate_model``
    (one job per variant: every seed's model predicted and scored on every split of EVAL_SPLITS)."""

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
        """Every seed's model (``model_seed{seed}``) and, for every split of EVAL_SPLITS, the files
        the variant reads (the same for every seed)."""
        v = wildcards.variant
        files: dict[str, Any] = {
            evaluate_key(s, "", "model"): MODEL.format(variant=v, seed=s) for s in variant_seeds(self.cfg, v)
        }
        for split in EVAL_SPLITS:
            files.update(variant_inputs(self.cfg, wildcards.variant, split))
        files["tracking"] = self.tracking_marker
        return files

    def train_config(self, wildcards) -> dict:
        """``params.config`` of ``train_model`` (``core.config_contract.declare``): what a trained
        model depends on. The shared ``training`` settings but not how the model is later predicted
        (``training.predict``), except the window, which its model file records as the one to
        predict with; the variant's entry but not its display and ablation keys, so that
        relabelling, recolouring or re-parenting a variant never retrains it;
        ``uncertainty.weighting`` for the variants trained with it."""
        v = wildcards.variant
        paths = [
            "data.name",
            "tracking.uri",
            "tracking.experiment",
            "tracking.log_models",
            "device",
            "training",
            "-training.predict",
            "training.predict.window",
            f"variants.{v}",
            *(f"-variants.{v}.{key}" for key in DISPLAY_KEYS + ABLATION_KEYS),
        ]
        if training_entry(self.cfg, v).get("uncertainty_weighting"):
            paths.append("uncertainty.weighting")
        return declare(self.cfg, paths)

    def window(self, wildcards) -> int | str:
        """The variant's prediction window (frames, or "scan")."""
        return predict_window(self.cfg, wildcards.variant)

    def seed_groups(self) -> list[tuple[str, list[int], list[str]]]:
        """``(rule name, seeds, variants)`` of the ``evaluate_model`` rules: one rule per distinct seed
        list, because a rule's outputs cannot depend on its wildcards. The variants trained with the
        top-level seeds are ``evaluate_model``; another list is ``evaluate_model_seeds_0_1_2``."""
        groups: dict[tuple[int, ...], list[str]] = {}
        for name in variant_order(self.cfg):
            groups.setdefault(tuple(variant_seeds(self.cfg, name)), []).append(name)
        top = tuple(int(s) for s in self.cfg["seeds"])
        return [
            (
                "evaluate_model" if seeds == top else "evaluate_model_seeds_" + "_".join(map(str, seeds)),
                list(seeds),
                names,
            )
            for seeds, names in groups.items()
        ]

    @staticmethod
    def evaluate_outputs(seeds: list[int]) -> dict[str, str]:
        """Named outputs of an ``evaluate_model`` rule (wildcard ``{variant}``): for every seed and
        split, ``seed{seed}_{split}_predictions``, ``..._table``, ``..._summary`` at the
        per-(variant, seed) paths of docs/design.md, so downstream rules ask for the same files as before."""
        out = {}
        for seed in seeds:
            for split in EVAL_SPLITS:
                for what, pattern in (("predictions", PREDICTIONS), ("table", PER_SCAN), ("summary", SUMMARY)):
                    path = pattern.replace("{seed}", str(seed)).replace("{split}", split)
                    out[evaluate_key(seed, split, what)] = path
        return out
