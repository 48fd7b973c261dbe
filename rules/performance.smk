# Rules of the 'performance' stage (see docs/design.md): sequence scaling of the temporal module,
# streaming inference speed, and the wall time of every benchmarked job of this run.
# Benchmarks take every core they are given (threads: 2) so no other job shares them while timing.
# What the rules read from the config is in ultrasodm.bench.plan (tested there).
from ultrasodm.bench import plan as perf_plan

# The variants streamed frame by frame (those whose stages name streaming); the scaling benchmark
# measures the temporal module of the variant with role: full.
STREAMING_VARIANTS = perf_plan.streaming_variants(config)
RUNTIME_OUTPUTS = {
    "csv": "reports/tables/runtime.csv",
    "md": "reports/tables/runtime.md",
    "png": "reports/figures/runtime.png",
    "pdf": "reports/figures/runtime.pdf",
    "json": "benchmarks/performance/runtime.json",
}


rule benchmark_sequence_scaling:
    output:
        json="benchmarks/performance/sequence_scaling.json",
        csv="benchmarks/performance/sequence_scaling.csv",
        png=report(
            "reports/figures/sequence_scaling.png",
            caption="../workflow/report/sequence_scaling.rst",
            category="Performance",
        ),
        pdf="reports/figures/sequence_scaling.pdf",
    log:
        "logs/benchmarks/performance/sequence_scaling.log",
    benchmark:
        "benchmarks/performance/sequence_scaling.tsv"
    conda:
        ENV
    threads: 2
    params:
        settings=perf_plan.scaling_settings(config),
    script:
        "../workflow/scripts/benchmark_sequence_scaling.py"


rule benchmark_streaming:
    input:
        unpack(lambda wc: perf_plan.streaming_inputs(config, wc.variant, SEEDS[0])),
    output:
        json="benchmarks/performance/streaming_{variant}.json",
        csv="benchmarks/performance/streaming_per_frame_{variant}.csv",
        png=report(
            "reports/figures/streaming_{variant}.png",
            caption="../workflow/report/streaming.rst",
            category="Performance",
            subcategory="{variant}",
        ),
        pdf="reports/figures/streaming_{variant}.pdf",
    log:
        "logs/benchmarks/performance/streaming_{variant}.log",
    benchmark:
        "benchmarks/performance/streaming_{variant}.tsv"
    conda:
        ENV
    threads: 2
    params:
        settings=perf_plan.streaming_settings(config),
    script:
        "../workflow/scripts/benchmark_streaming.py"


rule collect_benchmarks:
    input:
        # every other final output: this rule runs after every benchmarked job
        lambda wc: perf_plan.runtime_inputs(final_targets(), RUNTIME_OUTPUTS.values()),
    output:
        csv=report(RUNTIME_OUTPUTS["csv"], caption="../workflow/report/runtime.rst", category="Performance"),
        md=RUNTIME_OUTPUTS["md"],
        png=report(RUNTIME_OUTPUTS["png"], caption="../workflow/report/runtime.rst", category="Performance"),
        pdf=RUNTIME_OUTPUTS["pdf"],
        json=RUNTIME_OUTPUTS["json"],
    log:
        "logs/reports/tables/runtime.log",
    conda:
        ENV
    threads: 1
    params:
        patterns=lambda wc: perf_plan.benchmark_patterns(workflow.rules),
        constraints={"variant": VARIANTS, "seed": SEEDS, "split": SPLITS},
        budget_s=30 * 60,
    script:
        "../workflow/scripts/collect_benchmarks.py"


register_final(
    "benchmarks/performance/sequence_scaling.json",
    "reports/figures/sequence_scaling.png",
    "reports/figures/sequence_scaling.pdf",
)
register_final(
    *expand(
        ["benchmarks/performance/streaming_{variant}.json", "reports/figures/streaming_{variant}.{ext}"],
        variant=STREAMING_VARIANTS,
        ext=["png", "pdf"],
    )
)
register_final(*RUNTIME_OUTPUTS.values())
