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
