"""Rule benchmark_sequence_scaling: Mamba vs transformer time and peak memory for L = 64 ... 4096."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.bench.scaling import ScalingSettings, benchmark_sequence_scaling

settings = ScalingSettings.from_dict(snakemake.params.settings)
benchmark_sequence_scaling(
    settings,
    json_path=snakemake.output.json,
    csv_path=snakemake.output.csv,
    png_path=snakemake.output.png,
    pdf_path=snakemake.output.pdf,
    threads=snakemake.threads,
)
