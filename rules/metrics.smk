# Rules of the 'metrics' stage (see docs/design.md). The metric functions live in
# ultrasodm.metrics; the evaluation rules of the prediction stage call them per scan.


# Time and peak memory of the TUS-REC metrics on a long full-size scan (1600 frames, 480 x 640,
# 100 landmarks): the issue's target is < 1.5 GB peak, where the official evaluation needs ~24 GB.
# It runs alone, like every benchmark (BENCH_THREADS: every core; see rules/performance.smk).
rule benchmark_metrics:
    output:
        json="benchmarks/metrics_tusrec.json",
    log:
        "logs/benchmarks/metrics_tusrec.log",
    benchmark:
        "benchmarks/metrics_tusrec.tsv"
    conda:
        ENV
    threads: BENCH_THREADS
    params:
        chunk_frames=config["evaluation"]["chunk_frames"],
        n_frames=config["performance"]["metrics_scan_frames"],
        image_size=config["performance"]["metrics_image_size"],
    script:
        "../workflow/scripts/benchmark_metrics.py"


register_final(rules.benchmark_metrics.output.json)
