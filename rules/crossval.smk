# Rules of the 'crossval' stage (see docs/design.md), on with split.cross_validate: every fold of
# the subjects takes the test role in turn, as the TUS-REC baselines evaluate. Each fold's run is
# this workflow again, as a Snakemake module whose config differs in its split only (every role
# shifted by the same number of folds: ultrasodm.data.crossval) and in its MLflow experiment
# (<experiment>-crossval-fold<k>). Its paths move under crossval/fold<k>/ of results/, logs/,
# benchmarks/ and reports/. The dataset and its validation report are shared: DATA_INPUT and
# VALIDATION_REPORT are local(), which the module's path rewriting leaves alone. Of a fold's run
# only what its tables need is built: every variant's trained models and test metrics, with the
# split, caches, flow and priors they need. Each fold caches and computes flow for its own splits.
# The configured test fold is not run again: its runs are the workflow's own (results/metrics/).
from ultrasodm.data.crossval import fold_configs
from ultrasodm.models.variants import variant_display
from ultrasodm.reporting.crossval import CROSSVAL_TABLES
from ultrasodm.reporting.jobs import TABLE_FORMATS

CROSSVAL = fold_configs(config)  # {"fold<k>": that run's config, None: the workflow's own}; empty when off
CROSSVAL_PER_SCAN = {}  # (fold, variant, seed) -> the run's per-scan test metrics

for _fold, _fold_config in CROSSVAL.items():
    # the configured test fold's runs are the workflow's own; another fold's, its module's
    _metrics = "results/metrics" if _fold_config is None else f"results/crossval/{_fold}/metrics"
    CROSSVAL_PER_SCAN.update({(_fold, v, s): f"{_metrics}/{v}/seed{s}/test_per_scan.csv" for v, s in RUNS})
    if _fold_config is None:
        continue

    module:
        name: _fold
        snakefile:
            "../Snakefile"
        config:
            _fold_config
        replace_prefix:
            {top: f"{top}crossval/{_fold}/" for top in ("results/", "logs/", "benchmarks/", "reports/")}

    _fold_rules = f"{_fold}_"

    use rule * from _fold exclude all, simulate_dataset, validate_dataset as _fold_rules*

    # --set-threads and --set-resources (profiles/slurm) name rules, and Snakemake applies them by
    # name: a fold's copy of a rule takes the threads and resources of the rule it copies.
    for _rule in list(workflow.rules):
        if _rule.name.startswith(_fold_rules):
            _rule.resources = workflow.get_rule(_rule.name[len(_fold_rules) :]).resources.copy()


if CROSSVAL:

    rule crossval_tables:
        input:
            per_scan=list(CROSSVAL_PER_SCAN.values()),
        output:
            **{
                f"{spec.name}_{fmt}": f"reports/tables/{spec.name}.{fmt}"
                for spec in CROSSVAL_TABLES
                for fmt in TABLE_FORMATS
            },
            runs="reports/tables/crossval_runs.csv",
        log:
            "logs/reports/tables/crossval_tables.log",
        benchmark:
            "benchmarks/reports/tables/crossval_tables.tsv"
        conda:
            ENV
        threads: 1
        params:
            runs=[list(k) for k in CROSSVAL_PER_SCAN],
            display=variant_display(config),
        script:
            "../workflow/scripts/crossval_tables.py"

    register_final(*rules.crossval_tables.output)
