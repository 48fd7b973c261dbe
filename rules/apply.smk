# Rules of the 'apply' stage (see docs/design.md, ultrasodm.submission.apply): the best seed of each variant
# (validation metric) is applied to the RAW scans of the held-out split through the same code as
# `ultrasodm predict`, exported in the TUS-REC submission form (`ultrasodm export`) and scored from
# the exported arrays (`ultrasodm score`), so the pipeline and the command line share one path.
# Input functions of this stage live in rules/common.smk (lint: no functions beside rules).


rule select_best_model:
    input:
        summaries=expand("results/metrics/{{variant}}/seed{seed}/val_summary.json", seed=SEEDS),
    output:
        best="results/apply/{variant}/best_seed.json",
    log:
        "logs/apply/{variant}/best_seed.log",
    benchmark:
        "benchmarks/apply/{variant}/best_seed.tsv"
    conda:
        ENV
    threads: 1
    params:
        seeds=SEEDS,
        metric=APPLY["select_metric"],
    script:
        "../workflow/scripts/select_best_model.py"


rule apply_best_model:
    input:
        unpack(apply_best_model_inputs),
    output:
        predictions="results/apply/{variant}/{split}/predictions.h5",
        summary="results/apply/{variant}/{split}/summary.csv",
    log:
        "logs/apply/{variant}/{split}/predictions.log",
    benchmark:
        "benchmarks/apply/{variant}/{split}/predict.tsv"
    conda:
        ENV
    threads: 1
    params:
        seeds=SEEDS,
    script:
        "../workflow/scripts/apply_best_model.py"


rule export_predictions:
    input:
        predictions="results/apply/{variant}/{split}/predictions.h5",
        root=DATA_ROOT,
    output:
        export=_apply_export_dir("results/apply/{variant}/{split}/export"),
    log:
        "logs/apply/{variant}/{split}/export.log",
    benchmark:
        "benchmarks/apply/{variant}/{split}/export.tsv"
    conda:
        ENV
    threads: 1
    params:
        chunk_frames=config["evaluation"]["chunk_frames"],
        compression=APPLY["compression"],
    script:
        "../workflow/scripts/export_predictions.py"


rule score_exports:
    input:
        export="results/apply/{variant}/{split}/export",
        predictions="results/apply/{variant}/{split}/predictions.h5",
        best="results/apply/{variant}/best_seed.json",
        root=DATA_ROOT,
        tracking=TRACKING_MARKER,
    output:
        table="results/apply/{variant}/{split}/scores.csv",
        summary="results/apply/{variant}/{split}/scores.json",
    log:
        "logs/apply/{variant}/{split}/scores.log",
    benchmark:
        "benchmarks/apply/{variant}/{split}/score.tsv"
    conda:
        ENV
    threads: 1
    script:
        "../workflow/scripts/score_exports.py"


rule tabulate_apply_scores:
    input:
        summaries=expand("results/apply/{variant}/{split}/scores.json", variant=VARIANTS, split=APPLY_SPLIT),
    output:
        table=report(
            f"reports/tables/tusrec_{APPLY_SPLIT}_scores.csv",
            caption="../workflow/report/tusrec_scores.rst",
            category="TUS-REC export",
        ),
    log:
        f"logs/tables/tusrec_{APPLY_SPLIT}_scores.log",
    benchmark:
        f"benchmarks/tables/tusrec_{APPLY_SPLIT}_scores.tsv"
    conda:
        ENV
    threads: 1
    params:
        variants=VARIANTS,
    script:
        "../workflow/scripts/tabulate_apply_scores.py"


register_final(
    *expand(
        "results/apply/{variant}/{split}/{name}",
        variant=VARIANTS,
        split=APPLY_SPLIT,
        name=["summary.csv", "scores.csv", "scores.json"],
    ),
    f"reports/tables/tusrec_{APPLY_SPLIT}_scores.csv",
)
