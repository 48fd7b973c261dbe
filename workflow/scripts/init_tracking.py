"""Rule init_tracking: create the MLflow schema and experiment once; write the marker."""

import sys

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.core.tracking import init_tracking

    marker = init_tracking(smk.params.tracking, smk.output.marker)
    print(f"init_tracking: {marker}", file=sys.stderr)
    if marker.get("view_url"):
        print(f"compare the models (after `mlflow ui ...`, README): {marker['view_url']}", file=sys.stderr)
