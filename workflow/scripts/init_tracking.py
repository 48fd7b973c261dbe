"""Rule init_tracking: create the MLflow schema and experiment once; write the marker."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.tracking import init_tracking

marker = init_tracking(snakemake.params.tracking, snakemake.output.marker)
print(f"init_tracking: {marker}", file=sys.stderr)
if marker.get("view_url"):
    print(f"compare the models (after `mlflow ui ...`, README): {marker['view_url']}", file=sys.stderr)
