"""What the uncertainty stage's optional parts depend on in the config, for the rule files'
plans (``ultrasodm.hitl.plan``, ``ultrasodm.submission.plan``): imports nothing heavy, as they run
when Snakemake parses the rules."""

from __future__ import annotations

from typing import Any, Mapping

ACQUISITION_CLASSIFIER = "results/uncertainty/{variant}/acquisition.json"
ERROR_MODEL = "results/uncertainty/{variant}/error_model.pkl"


def error_model_enabled(cfg: Mapping[str, Any]) -> bool:
    """Whether the pipeline fits the label-free error model (``ultrasodm.uncertainty.error_model``):
    it is a candidate. Then ``calibrate_uncertainty`` writes ``ERROR_MODEL`` and reads the flow of
    the validation and test splits (the frame diagnostics)."""
    return "error_model" in cfg["uncertainty"]["estimators"]["candidates"]


def acquisition_enabled(cfg: Mapping[str, Any]) -> bool:
    """Whether the pipeline fits the acquisition estimator (``ultrasodm.uncertainty.acquisition``):
    it is a candidate and the data are synthetic (the classifier learns the simulator's event codes
    of the train split). Then ``calibrate_uncertainty`` writes ``ACQUISITION_CLASSIFIER``."""
    return cfg["data"]["source"] == "synthetic" and "acquisition" in cfg["uncertainty"]["estimators"]["candidates"]
