"""Rule preprocess: cache one split's valid scans at model resolution with labels."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import set_threads
from ultrasodm.data.preprocess import preprocess_split

set_threads(snakemake.threads)
try:
    n = preprocess_split(
        snakemake.input.report,
        snakemake.input.split,
        snakemake.wildcards.split,
        snakemake.output.cache,
        snakemake.params.image_size,
        dataset=snakemake.params.dataset,
    )
    print(f"{snakemake.output.cache}: {n} scans", file=sys.stderr)
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
