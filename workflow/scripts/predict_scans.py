"""Rule predict_scans: sliding-window prediction of every scan of one split, chained to T_{0<-i}."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.predict.window import predict_scans
from ultrasodm.training.data import SplitFiles

split = snakemake.wildcards.split
inp = snakemake.input
files = SplitFiles(
    inp[f"{split}_cache"], inp.get(f"{split}_flow"), inp.get(f"{split}_embedding"), inp.get(f"{split}_group")
)
try:
    predict_scans(
        inp.model,
        files,
        snakemake.output.predictions,
        window=snakemake.params.window,
        stride=snakemake.params.predict["stride"],
        batch_size=snakemake.params.predict["batch_size"],
        device=snakemake.params.device,
        threads=snakemake.threads,
        split=split,
        seed=int(snakemake.wildcards.seed),
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
