"""Rule validate_dataset: check every file of the dataset root, write the validation report."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.data.validate import run_validation

try:
    run_validation(
        snakemake.input.root,
        snakemake.output.report,
        min_frames=snakemake.params.min_frames,
        skip_bad=snakemake.params.skip_bad,
        ortho_tol=snakemake.params.rotation_tol,
    )
except DataError as exc:  # one line per problem, no traceback
    print(exc, file=sys.stderr)
    sys.exit(1)
