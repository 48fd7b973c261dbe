"""Rule make_tables: Table 1, Table 2 and the TUS-REC table (CSV, Markdown, LaTeX, HTML)."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.reporting.collect import run_paths
from ultrasodm.reporting.jobs import make_metric_tables, table_outputs
from ultrasodm.reporting.tables import METRIC_TABLES

try:
    per_scan = run_paths(snakemake.input.per_scan, snakemake.params.runs)
    make_metric_tables(per_scan, table_outputs(dict(snakemake.output.items()), METRIC_TABLES), snakemake.params.display)
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
