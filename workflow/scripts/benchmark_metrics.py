"""Benchmark of ultrasodm.metrics.tusrec_metrics (rule benchmark_metrics, or standalone:
``python workflow/scripts/benchmark_metrics.py --out benchmarks/metrics_tusrec.json``)."""

import sys

from ultrasodm.bench.metrics import main, run_benchmark

if "snakemake" in globals():
    sys.stderr = open(snakemake.log[0], "w")  # noqa: F821 - injected by Snakemake
    doc = run_benchmark(
        snakemake.output.json,  # noqa: F821
        chunk_frames=snakemake.params.chunk_frames,  # noqa: F821
        n_frames=snakemake.params.n_frames,  # noqa: F821
        image_size=snakemake.params.image_size,  # noqa: F821
        threads=snakemake.threads,  # noqa: F821
    )
    print(f"tusrec_metrics: {doc['wall_s']:.1f} s, peak RSS {doc['peak_rss_mb']:.0f} MB", file=sys.stderr)
else:
    sys.exit(main())
