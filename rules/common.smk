# Shared set-up of every stage: config validation (which also fills defaults), wildcard
# constraints built from the configured values, and the registry of final targets.
from snakemake.utils import validate

from ultrasodm.core.config import drop_unset_variants

drop_unset_variants(config)  # an overlay's `variants: {name: null}` runs the other rows only
validate(config, schema="../workflow/schemas/config.schema.yaml")


ENV = "../envs/ultrasodm.yaml"
DATA_ROOT = config["data"]["root"]
# The dataset as a rule's input. local() keeps a module's path rewriting off it, so that the fold
# modules of cross-validation (rules/crossval.smk) read this one dataset, not a copy of their own.
DATA_INPUT = local(DATA_ROOT)
SPLITS = ["train", "val", "test"]
from ultrasodm.models.variants import all_seeds, check_ablation_chain, hitl_seeds, variant_runs

VARIANTS = list(config.get("variants", {}))
SEEDS = [str(s) for s in config["seeds"]]  # the top-level seeds (a variant may train with its own list)
# every trained (variant, seed): a variant's own `seeds` or the top-level ones
RUNS = [(v, str(s)) for v, s in variant_runs(config)]
# a buildup row differs from its parent in exactly the factors it declares (else a ConfigError here)
ABLATION_PARENTS = check_ablation_chain(config)
# the seeds of the HITL layer (uncertainty.seeds, null: the top-level seeds), seeds of every HITL variant
HITL_SEEDS = [str(s) for s in hitl_seeds(config)]


def _alternatives(values):
    return "|".join(re.escape(v) for v in values) if values else "(?!)"


wildcard_constraints:
    split=_alternatives(SPLITS),
    variant=_alternatives(VARIANTS),
    seed=_alternatives([str(s) for s in all_seeds(config)]),


# A job reads the config that its params declare: `config=declare("training.predict", ...)` hands
# the job (through ultrasodm.core.rulekit.job_config) those paths of the config and nothing else, so
# what it reads is what reruns it. A "-path" leaves that key out ("training", "-training.predict": a
# trained model does not depend on how it is later predicted); "{variant}" is the job's wildcard.
# The tiny workflow test records every job's reads and checks that they are declared.
from ultrasodm.core.config_contract import declarer

declare = declarer(config)
# what every MLflow-tracked job reads: its dataset's name and the store
TRACKED = ("data.name", "tracking.uri", "tracking.experiment")


# Each rules/<stage>.smk registers what `rule all` builds, so adding a stage touches one file.
_FINAL_TARGETS = []


def register_final(*paths):
    _FINAL_TARGETS.extend(str(p) for p in paths)


def final_targets():
    return list(dict.fromkeys(_FINAL_TARGETS))


# Benchmarks ask for every core of the run so that nothing runs beside them (rules/performance.smk).
# Runs that execute nothing (--report, --lint) have no --cores: the value does not matter there.
from snakemake.exceptions import WorkflowError


def _run_cores():
    try:
        return workflow.cores
    except WorkflowError:
        return 1


BENCH_THREADS = _run_cores()


# Tracked rules take the MLflow store's small marker as input, never the database, wrapped in
# ancient() so that re-creating the store does not make every trained model out of date
# (rules/tracking.smk writes it). Defined here, before any stage's rule file is included.
TRACKING_MARKER_PATH = "results/mlflow/initialised.json"
TRACKING_MARKER = ancient(TRACKING_MARKER_PATH)
