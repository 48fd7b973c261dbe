# Rules of the 'apply' stage (see docs/design.md, ultrasodm.submission): the best seed of each
# variant (validation metric) is applied to the RAW scans of the held-out split through the same
# code as `ultrasodm predict`, exported in the TUS-REC submission form (`ultrasodm export`) and
# scored from the exported arrays (`ultrasodm score`), so the pipeline and the command line share
# one path. Input functions and outputs: ultrasodm.submission.plan (tested there).
from ultrasodm.submission.plan import ApplyPlan

APPLY = ApplyPlan(config, HITL_SEEDS, DATA_ROOT, TRACKING_MARKER)
# the variants applied (apply.variants, null: all), in row order
APPLY_VARIANTS = [v for v in VARIANTS if config["apply"]["variants"] is None or v in config["apply"]["variants"]]


# One job per variant runs the stage's four steps in sequence (select_best_model,
# apply_best_model, export_predictions, score_exports: ultrasodm.submission.jobs), each named with
# its time in the log: one start-up of Python, torch and MLflow instead of four.
rule apply_best_model:
    input:
        unpack(APPLY.inputs),
    output:
        **APPLY.outputs(directory),
    log:
        f"logs/apply/{{variant}}/{APPLY.split}/apply.log",
    benchmark:
        f"benchmarks/apply/{{variant}}/{APPLY.split}/apply.tsv"
    conda:
        ENV
    threads: 1
    params:
        seeds=APPLY.seeds,  # of the variant: its training seeds, or the HITL seeds where it is gated
        split=APPLY.split,
        # what the result depends on besides the inputs: how the scans are read, preprocessed and
        # predicted, as the rules upstream did
        config=declare(
            *TRACKED,
            "device",
            "apply",
            "-apply.variants",
            "evaluation.chunk_frames",
            "preprocess.image_size",
            "flow",
            "grouping",
            "-grouping.figure_scan",
            "training.predict",
            "training.curriculum.end",
            "uncertainty.k",
            "uncertainty.seed",
            "uncertainty.passes_per_call",
            "variants.{variant}",
        ),
    script:
        "../workflow/scripts/apply_best_model.py"


rule tabulate_apply_scores:
    input:
        summaries=APPLY.scores(APPLY_VARIANTS),
    output:
        table=report(
            f"reports/tables/tusrec_{APPLY.split}_scores.csv",
            caption="../workflow/report/tusrec_scores.rst",
            category="TUS-REC export",
        ),
    log:
        f"logs/tables/tusrec_{APPLY.split}_scores.log",
    benchmark:
        f"benchmarks/tables/tusrec_{APPLY.split}_scores.tsv"
    conda:
        ENV
    threads: 1
    params:
        variants=APPLY_VARIANTS,
    script:
        "../workflow/scripts/tabulate_apply_scores.py"


register_final(*APPLY.final_outputs(APPLY_VARIANTS), f"reports/tables/tusrec_{APPLY.split}_scores.csv")
