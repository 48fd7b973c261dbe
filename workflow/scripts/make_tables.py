"""Rule make_tables: Table 1, Table 2 and the TUS-REC table (CSV, Markdown, LaTeX, HTML)."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.collect import run_paths
    from ultrasodm.reporting.jobs import make_metric_tables, table_outputs
    from ultrasodm.reporting.tables import METRIC_TABLES

    per_scan = run_paths(smk.input.per_scan, smk.params.runs)
    make_metric_tables(per_scan, table_outputs(dict(smk.output.items()), METRIC_TABLES), smk.params.display)
