"""Rule apply_best_model: predict the raw held-out scans with the chosen seed (ultrasodm predict's path)."""

import sys
from pathlib import Path

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.submission.apply import PREDICTIONS_FILE, SUMMARY_FILE, apply_best_model

inp, out = snakemake.input, snakemake.output
out_dir = Path(out.predictions).parent
assert Path(out.predictions).name == PREDICTIONS_FILE and Path(out.summary) == out_dir / SUMMARY_FILE
try:
    seeds = snakemake.params.seeds
    calibrations = dict(zip(seeds, inp.calibrations)) if "calibrations" in inp.keys() else None
    apply_best_model(
        snakemake.config,
        snakemake.wildcards.variant,
        inp.best,
        dict(zip(seeds, inp.models)),
        inp.root,
        inp.split,
        snakemake.wildcards.split,
        out_dir,
        report_path=inp.report,
        encoder=inp.get("encoder"),
        calibrations=calibrations,
        threads=snakemake.threads,
    )
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
