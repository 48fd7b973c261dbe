# Shared set-up of every stage: config validation (which also fills defaults), wildcard
# constraints built from the configured values, and the registry of final targets.
import json
from pathlib import Path

from snakemake.utils import validate

validate(config, schema="../workflow/schemas/config.schema.yaml")


ENV = "../envs/ultrasodm.yaml"
DATA_ROOT = config["data"]["root"]
SPLITS = ["train", "val", "test"]
VARIANTS = list(config.get("variants", {}))
SEEDS = [str(s) for s in config["seeds"]]


def _alternatives(values):
    return "|".join(re.escape(v) for v in values) if values else "(?!)"


wildcard_constraints:
    split=_alternatives(SPLITS),
    variant=_alternatives(VARIANTS),
    seed=_alternatives(SEEDS),


# Each rules/<stage>.smk registers what `rule all` builds, so adding a stage touches one file.
_FINAL_TARGETS = []


def register_final(*paths):
    _FINAL_TARGETS.extend(str(p) for p in paths)


def final_targets():
    return list(dict.fromkeys(_FINAL_TARGETS))


# ---- input functions of the apply stage (rules/apply.smk) ----
from snakemake.exceptions import WorkflowError

from ultrasodm.models.variants import needs_priors as _apply_needs_priors
from ultrasodm.models.variants import variant_spec as _apply_variant_spec
from ultrasodm.models.variants import variants_with_stage as _variants_with_stage

APPLY = config["apply"]
APPLY_SPLIT = APPLY["split"]


def _apply_calibrations(variant):
    """Gate thresholds of every seed (the uncertainty stage calibrates each (variant, seed); the
    job uses those of the chosen seed), when this variant gets the uncertainty layer."""
    if not (APPLY["uncertainty"] and variant in _variants_with_stage(config, "uncertainty")):
        return {}
    try:
        calibrate = rules.calibrate_uncertainty
    except WorkflowError:  # the uncertainty stage is not in this workflow: sigma^2 without levels
        return {}
    return {"calibrations": expand(calibrate.output.thresholds, variant=variant, seed=SEEDS)}


def apply_best_model_inputs(wildcards):
    files = {
        "best": f"results/apply/{wildcards.variant}/best_seed.json",
        "models": expand("results/models/{variant}/seed{seed}/model.pt", variant=wildcards.variant, seed=SEEDS),
        "split": "results/splits/split.json",
        "report": "results/validation/report.json",
        "root": DATA_ROOT,
    }
    if _apply_needs_priors(_apply_variant_spec(config, wildcards.variant)):
        files["encoder"] = "results/contrastive/encoder.pt"
    files.update(_apply_calibrations(wildcards.variant))
    return files


def _apply_export_dir(path):
    return directory(path) if APPLY["keep_exports"] else temp(directory(path))
