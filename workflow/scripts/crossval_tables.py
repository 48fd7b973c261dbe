"""Rule crossval_tables: Table 1, Table 2 and the TUS-REC table over every fold and seed of the
cross-validation (mean (SD) over folds and seeds), and one row per run."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.crossval import CROSSVAL_TABLES, crossval_tables
    from ultrasodm.reporting.jobs import table_outputs

    runs = {tuple(key): path for key, path in zip(smk.params.runs, smk.input.per_scan)}
    outputs = dict(smk.output.items())
    crossval_tables(runs, table_outputs(outputs, CROSSVAL_TABLES), outputs["runs"], smk.params.display)
