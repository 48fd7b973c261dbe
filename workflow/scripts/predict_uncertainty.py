"""Rule predict_uncertainty: MC-dropout sliding-window prediction (mu, sigma^2) of one split."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.hitl.jobs import predict_uncertainty_job
from ultrasodm.training.data import SplitFiles

split = snakemake.wildcards.split
inp = snakemake.input
files = SplitFiles(
    inp[f"{split}_cache"], inp.get(f"{split}_flow"), inp.get(f"{split}_embedding"), inp.get(f"{split}_group")
)
try:
    predict_uncertainty_job(
        snakemake.config, inp.model, files, snakemake.output.predictions, split, threads=snakemake.threads
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
