"""Rule benchmark_streaming: per-frame streaming vs re-running the window, full model, K MC passes."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.bench.streaming import StreamingSettings, benchmark_streaming

inp = snakemake.input
split_files = {name: inp.get(name) for name in ("cache", "flow", "embedding", "group")}
benchmark_streaming(
    inp.model,
    split_files,
    StreamingSettings.from_dict(snakemake.params.settings),
    json_path=snakemake.output.json,
    csv_path=snakemake.output.csv,
    png_path=snakemake.output.png,
    pdf_path=snakemake.output.pdf,
    thresholds_path=inp.get("thresholds"),
    encoder_path=inp.get("encoder"),
    threads=snakemake.threads,
)
