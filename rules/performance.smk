# Rules of the 'performance' stage (see docs/design.md): sequence scaling of the temporal module,
# streaming inference speed, a machine-speed reference, and the wall time of every benchmarked
# job of this run. Input functions and settings: ultrasodm.bench.plan (tested there).
#
# Benchmarks run alone: each asks for every core of the run (threads: workflow.cores). Snakemake
# starts a job only when its threads are free, so a benchmark starts when nothing else runs and
# nothing starts beside it until it ends. (A resource token such as `resources: exclusive=1` would
# only keep the benchmarks apart from each other, not from the other jobs.) The timed code uses the
# threads it is given, except the machine-speed reference, which times one thread on purpose.
# On a cluster every job has its own allocation; profiles/slurm sets their threads.
# (BENCH_THREADS: rules/common.smk, also used by benchmark_metrics in rules/metrics.smk.)
from ultrasodm.bench.plan import (
    MACHINE_SPEED,
    BenchPlan,
    estimator_settings,
    scaling_settings,
    streaming_settings,
)

# The variants streamed frame by frame: those whose stages name streaming (BENCH.streaming_variants);
# the scaling benchmark measures the temporal module of the variant with role: full.
RUNTIME_OUTPUTS = {
    "csv": "reports/tables/runtime.csv",
    "md": "reports/tables/runtime.md",
    "png": "reports/figures/runtime.png",
    "pdf": "reports/figures/runtime.pdf",
    "json": "benchmarks/performance/runtime.json",
}
BENCH = BenchPlan(config, HITL_SEEDS, final_targets, RUNTIME_OUTPUTS.values(), workflow)


rule benchmark_machine_speed:
    output:
        json=MACHINE_SPEED,
    log:
        "logs/benchmarks/performance/machine_speed.log",
    benchmark:
        "benchmarks/performance/machine_speed.tsv"
    conda:
        ENV
    threads: BENCH_THREADS
    params:
        seed=config["seed"],
    script:
        "../workflow/scripts/benchmark_machine_speed.py"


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
    threads: BENCH_THREADS
    params:
        settings=scaling_settings(config),
    script:
        "../workflow/scripts/benchmark_sequence_scaling.py"


# FLOPs of a training step and of the whole training of every network variant at the run's
# resolution (ultrasodm.bench.training_cost): counted, not timed, so it needs no GPU and no core of
# its own; docs/cluster.md turns the paper-scale config's count into GPU-hours.
rule count_training_flops:
    output:
        json="benchmarks/performance/training_flops.json",
    log:
        "logs/benchmarks/performance/training_flops.log",
    benchmark:
        "benchmarks/performance/training_flops.tsv"
    conda:
        ENV
    threads: 1
    params:
        config=declare("training", "variants", "preprocess.image_size", "contrastive.embedding_dim"),
        windows=2,
    script:
        "../workflow/scripts/count_training_flops.py"


# Streaming cost per frame of each uncertainty estimator of a HITL variant (all its seeds); read by
# summarize_uncertainty (rules/hitl.smk), so it exists only for the HITL variants.
rule benchmark_estimators:
    input:
        unpack(BENCH.estimator_inputs),
    output:
        json="benchmarks/performance/estimators/{variant}.json",
    log:
        "logs/benchmarks/performance/estimators/{variant}.log",
    benchmark:
        "benchmarks/performance/estimators/{variant}.tsv"
    conda:
        ENV
    threads: BENCH_THREADS
    params:
        settings=estimator_settings(config),
    script:
        "../workflow/scripts/benchmark_estimators.py"


rule benchmark_streaming:
    input:
        unpack(BENCH.streaming_inputs),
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
    threads: BENCH_THREADS
    params:
        settings=streaming_settings(config),
    script:
        "../workflow/scripts/benchmark_streaming.py"


rule collect_benchmarks:
    input:
        # every other final output: this rule runs after every benchmarked job
        unpack(BENCH.runtime_inputs),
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
        patterns=BENCH.benchmark_patterns,
        constraints={"variant": VARIANTS, "seed": [str(s) for s in all_seeds(config)], "split": SPLITS},
        budget_s=30 * 60,
        # the rules whose jobs are the learning the budget is for (their share is reported): the
        # pose networks and the contrastive frame encoder (= ultrasodm.bench.runtime.TRAINING_RULES)
        training_rules=["train_model", "pretrain_contrastive"],
        # the bytes each stage leaves on disk (a TUS-REC-size run sizes its cluster storage by them)
        disk_root="results",
    script:
        "../workflow/scripts/collect_benchmarks.py"


register_final(
    MACHINE_SPEED,
    "benchmarks/performance/training_flops.json",
    "benchmarks/performance/sequence_scaling.json",
    "reports/figures/sequence_scaling.png",
    "reports/figures/sequence_scaling.pdf",
)
register_final(
    *expand(
        ["benchmarks/performance/streaming_{variant}.json", "reports/figures/streaming_{variant}.{ext}"],
        variant=BENCH.streaming_variants,
        ext=["png", "pdf"],
    )
)
register_final(*RUNTIME_OUTPUTS.values())
