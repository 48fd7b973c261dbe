"""Benchmark of ultrasodm.metrics.tusrec_metrics (rule benchmark_metrics, or standalone:
``python workflow/scripts/benchmark_metrics.py --out benchmarks/metrics_tusrec.json``)."""

import sys

if "snakemake" in globals():
    from ultrasodm.core.rulekit import rule_job

    with rule_job(snakemake) as smk:
        from ultrasodm.bench.metrics import run_benchmark

        doc = run_benchmark(
            smk.output.json,
            chunk_frames=smk.params.chunk_frames,
            n_frames=smk.params.n_frames,
            image_size=smk.params.image_size,
            threads=smk.threads,
        )
        print(f"tusrec_metrics: {doc['wall_s']:.1f} s, peak RSS {doc['peak_rss_mb']:.0f} MB", file=sys.stderr)
else:
    from ultrasodm.bench.metrics import main

    sys.exit(main())
