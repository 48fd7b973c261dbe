"""Rule export_predictions: the four TUS-REC DDFs (GP, GL, LP, LL) of every predicted scan."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import set_threads
from ultrasodm.submission.export import export_predictions

set_threads(snakemake.threads)
try:
    export_predictions(
        snakemake.input.predictions,
        snakemake.input.root,
        snakemake.output.export,
        chunk_frames=snakemake.params.chunk_frames,
        compression=snakemake.params.compression,
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
