"""Rule precompute_flow: optical flow between consecutive frames of every scan of one split."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import set_threads
from ultrasodm.priors.flow import precompute_flow

set_threads(snakemake.threads)
try:
    precompute_flow(snakemake.input.cache, snakemake.output.flow, snakemake.params.flow, snakemake.output.throughput)
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
