# Rules of the 'hitl' stage (see docs/design.md): the paper's Human-in-the-Loop layer for the
# variants whose `stages` name uncertainty, every seed. MC-dropout prediction of the validation and test
# scans; the uncertainty estimators compared on the same frames over the seeds, the best on validation
# feeding the gate; thresholds tau1, tau2 calibrated on validation and scored on test; operator prompts against
# the simulator's injected events; saliency examples; closed-loop reacquisition by re-rendering
# critical frames. The prompt and reacquisition rules need the simulator's events and phantoms, so
# they run only on the synthetic data (data.source: synthetic).
# Input functions: ultrasodm.hitl.plan (tested there); rules/report.smk uses HITL too.
from ultrasodm.hitl.plan import HitlPlan

HITL = HitlPlan(config, HITL_SEEDS, DATA_ROOT, TRACKING_MARKER)
HITL_VARIANTS = HITL.variants


# Per (variant, seed) one job with the steps predict_uncertainty (validation, test): MC-dropout
# prediction of both splits in one start-up of Python and torch (ultrasodm.hitl.jobs.predict_job).
rule predict_uncertainty:
    input:
        unpack(HITL.predict_inputs),
    output:
        **HITL.predict_outputs(),
    log:
        "logs/uncertainty/{variant}/seed{seed}/predict.log",
    benchmark:
        "benchmarks/uncertainty/{variant}/seed{seed}/predict.tsv"
    conda:
        ENV
    threads: 1
    params:
        splits=list(HITL.splits),
        # the MC passes and the window
        config=declare(
            "device",
            "training.predict",
            "training.curriculum.end",
            "uncertainty.k",
            "uncertainty.seed",
            "uncertainty.passes_per_call",
        ),
    script:
        "../workflow/scripts/predict_uncertainty.py"


# Per variant one job, once every seed's predictions exist: step compare_estimators (MC dropout,
# seed ensemble and, for a heteroscedastic variant, its head and their sum, on the same frames; the
# best on validation writes the gate files every later rule reads), then step
# calibrate_uncertainty of every seed (ultrasodm.hitl.jobs.uncertainty_job).
rule calibrate_uncertainty:
    input:
        unpack(HITL.calibrate_inputs),
    output:
        **HITL.calibrate_outputs(),
    log:
        "logs/uncertainty/{variant}/calibrate.log",
    benchmark:
        "benchmarks/uncertainty/{variant}/calibrate.tsv"
    conda:
        ENV
    threads: 1
    params:
        seeds=HITL.seeds,
        # estimators, calibration, the diagnostics' history, the prompts' gate; the trajectory
        # intervals' FD and DE are the evaluation's
        config=declare(
            *TRACKED,
            "uncertainty.k",
            "uncertainty.estimators",
            "uncertainty.calibration",
            "uncertainty.intervals",
            "hitl.prompts.history",
            "hitl.prompts.gate",
            "hitl.prompts.false_alarm_rates",
            "evaluation.drift_points",
            "evaluation.rate_denominator",
        ),
    script:
        "../workflow/scripts/calibrate_uncertainty.py"


rule summarize_uncertainty:
    input:
        reports=HITL.runs("results/uncertainty/{variant}/seed{seed}/test_report.json"),
        estimators=HITL.per_variant("results/uncertainty/{variant}/estimators.json"),
        costs=HITL.per_variant("benchmarks/performance/estimators/{variant}.json"),
    output:
        estimators=report(
            "reports/tables/uncertainty_estimators.csv",
            caption="../workflow/report/uncertainty_reliability.rst",
            category="Uncertainty",
        ),
        table=report(
            "reports/tables/uncertainty_calibration.csv",
            caption="../workflow/report/uncertainty_reliability.rst",
            category="Uncertainty",
        ),
        png=report(
            "reports/figures/uncertainty_reliability.png",
            caption="../workflow/report/uncertainty_reliability.rst",
            category="Uncertainty",
        ),
        pdf="reports/figures/uncertainty_reliability.pdf",
        risk_png=report(
            "reports/figures/risk_coverage.png",
            caption="../workflow/report/risk_coverage.rst",
            category="Uncertainty",
        ),
        risk_pdf="reports/figures/risk_coverage.pdf",
    log:
        "logs/reports/uncertainty_reliability.log",
    benchmark:
        "benchmarks/reports/uncertainty_reliability.tsv"
    conda:
        ENV
    threads: 1
    script:
        "../workflow/scripts/summarize_uncertainty.py"


rule evaluate_prompts:
    input:
        unpack(HITL.prompt_inputs),
    output:
        confusion="results/hitl/prompts/{variant}/seed{seed}/confusion.csv",
        summary="results/hitl/prompts/{variant}/seed{seed}/summary.json",
        frames="results/hitl/prompts/{variant}/seed{seed}/test_frames.csv",
    log:
        "logs/hitl/prompts/{variant}/seed{seed}/evaluate.log",
    benchmark:
        "benchmarks/hitl/prompts/{variant}/seed{seed}/evaluate.tsv"
    conda:
        ENV
    threads: 1
    params:
        config=declare(*TRACKED, "hitl.prompts"),
    script:
        "../workflow/scripts/evaluate_prompts.py"


rule plot_prompt_confusion:
    input:
        confusions=HITL.runs("results/hitl/prompts/{variant}/seed{seed}/confusion.csv"),
        summaries=HITL.runs("results/hitl/prompts/{variant}/seed{seed}/summary.json"),
    output:
        table=report(
            "reports/tables/prompt_accuracy.csv",
            caption="../workflow/report/prompt_confusion.rst",
            category="Uncertainty",
        ),
        png=report(
            "reports/figures/prompt_confusion.png",
            caption="../workflow/report/prompt_confusion.rst",
            category="Uncertainty",
        ),
        pdf="reports/figures/prompt_confusion.pdf",
    log:
        "logs/reports/prompt_confusion.log",
    benchmark:
        "benchmarks/reports/prompt_confusion.tsv"
    conda:
        ENV
    threads: 1
    script:
        "../workflow/scripts/plot_prompt_confusion.py"


rule explain_saliency:
    input:
        unpack(HITL.saliency_inputs),
    output:
        png=report(
            "reports/figures/saliency_examples.png",
            caption="../workflow/report/saliency_examples.rst",
            category="Uncertainty",
        ),
        pdf="reports/figures/saliency_examples.pdf",
    log:
        "logs/reports/saliency_examples.log",
    benchmark:
        "benchmarks/reports/saliency_examples.tsv"
    conda:
        ENV
    threads: 1
    params:
        run=HITL.example_run,
        config=declare(
            "hitl.saliency", "training.predict.window", "training.curriculum.end", "uncertainty.k", "uncertainty.seed"
        ),
    script:
        "../workflow/scripts/explain_saliency.py"


rule reacquire_critical:
    input:
        unpack(HITL.reacquire_inputs),
    output:
        table="results/hitl/reacquisition/{variant}/seed{seed}/per_scan.csv",
        summary="results/hitl/reacquisition/{variant}/seed{seed}/summary.json",
    log:
        "logs/hitl/reacquisition/{variant}/seed{seed}/reacquire.log",
    benchmark:
        "benchmarks/hitl/reacquisition/{variant}/seed{seed}/reacquire.tsv"
    conda:
        ENV
    threads: 1
    params:
        # the scans are re-rendered, preprocessed and predicted as the rules upstream did
        config=declare(
            *TRACKED,
            "data.root",
            "device",
            "preprocess.image_size",
            "flow",
            "grouping",
            "-grouping.figure_scan",
            "training.predict",
            "training.curriculum.end",
            "uncertainty.k",
            "uncertainty.seed",
            "uncertainty.passes_per_call",
            "hitl.reacquisition",
        ),
    script:
        "../workflow/scripts/reacquire_critical.py"


rule plot_reacquisition:
    input:
        tables=HITL.runs("results/hitl/reacquisition/{variant}/seed{seed}/per_scan.csv"),
    output:
        table=report(
            "reports/tables/reacquisition.csv",
            caption="../workflow/report/reacquisition_drift.rst",
            category="Uncertainty",
        ),
        png=report(
            "reports/figures/reacquisition_drift.png",
            caption="../workflow/report/reacquisition_drift.rst",
            category="Uncertainty",
        ),
        pdf="reports/figures/reacquisition_drift.pdf",
    log:
        "logs/reports/reacquisition_drift.log",
    benchmark:
        "benchmarks/reports/reacquisition_drift.tsv"
    conda:
        ENV
    threads: 1
    script:
        "../workflow/scripts/plot_reacquisition.py"


if HITL.variants:
    register_final(
        "reports/tables/uncertainty_estimators.csv",
        "reports/tables/uncertainty_calibration.csv",
        "reports/figures/uncertainty_reliability.png",
        "reports/figures/uncertainty_reliability.pdf",
        "reports/figures/risk_coverage.png",
        "reports/figures/risk_coverage.pdf",
        "reports/figures/saliency_examples.png",
        "reports/figures/saliency_examples.pdf",
    )
    if HITL.synthetic:
        register_final(
            "reports/tables/prompt_accuracy.csv",
            "reports/figures/prompt_confusion.png",
            "reports/figures/prompt_confusion.pdf",
            "reports/tables/reacquisition.csv",
            "reports/figures/reacquisition_drift.png",
            "reports/figures/reacquisition_drift.pdf",
        )
