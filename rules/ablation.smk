# Rules of the ablation's effects (ultrasodm.reporting.effects, ultrasodm.metrics.effects): every
# variant with a `parent` against it, and the configured contrasts, paired scan by scan on the test
# split, seeds averaged, with a subject-cluster bootstrap CI and a Wilcoxon test over subjects.
# ABLATION_PARENTS (rules/common.smk) is the checked chain: each row differs from its parent in
# exactly the factors its `changes` declare.
ABLATION_CFG = config["ablation"]
ABLATION_CHANGES = {v: config["variants"][v]["changes"] for v in ABLATION_PARENTS}
# the contrasts whose two rows this config trains (a config may run a subset of the rows)
ABLATION_CONTRASTS = [pair for pair in ABLATION_CFG["contrasts"] if set(pair) <= set(VARIANTS)]
ABLATION_VARIANTS = sorted(
    set(ABLATION_PARENTS) | set(ABLATION_PARENTS.values()) | {v for pair in ABLATION_CONTRASTS for v in pair}
)
ABLATION_RUNS = [[v, s] for v, s in RUNS if v in ABLATION_VARIANTS]


rule ablation_effects:
    input:
        per_scan=[f"results/metrics/{v}/seed{s}/test_per_scan.csv" for v, s in ABLATION_RUNS],
    output:
        csv=report(
            "reports/tables/ablation_effects.csv",
            caption="../workflow/report/ablation_effects.rst",
            category="Accuracy",
            subcategory="Ablation effects",
        ),
        md="reports/tables/ablation_effects.md",
        summary="reports/tables/ablation_summary.md",
        power=report(
            "reports/tables/ablation_power.csv",
            caption="../workflow/report/ablation_effects.rst",
            category="Accuracy",
            subcategory="Ablation effects",
        ),
        png=report(
            "reports/figures/ablation_effects.png",
            caption="../workflow/report/ablation_effects.rst",
            category="Accuracy",
            subcategory="Ablation effects",
        ),
        pdf="reports/figures/ablation_effects.pdf",
    log:
        "logs/reports/tables/ablation_effects.log",
    benchmark:
        "benchmarks/reports/tables/ablation_effects.tsv"
    conda:
        ENV
    threads: 1
    params:
        runs=ABLATION_RUNS,
        parents=ABLATION_PARENTS,
        changes=ABLATION_CHANGES,
        ablation={**ABLATION_CFG, "contrasts": ABLATION_CONTRASTS},
        display=REPORT_VARIANTS,
    script:
        "../workflow/scripts/ablation_effects.py"


if ABLATION_PARENTS or ABLATION_CONTRASTS:
    register_final(*rules.ablation_effects.output)


# The drift claim: how drift grows along the test scans for the rows of ablation.drift_variants
# (the long-context row against the same network with 7-frame windows).
DRIFT_VARIANTS = [v for v in ABLATION_CFG["drift_variants"] if v in VARIANTS]
DRIFT_RUNS = [[v, s] for v, s in RUNS if v in DRIFT_VARIANTS]


rule plot_drift_curves:
    input:
        predictions=[f"results/predictions/{v}/seed{s}/test.h5" for v, s in DRIFT_RUNS],
        cache="results/cache/test.h5",
    output:
        csv=report(
            "reports/tables/drift_curves.csv",
            caption="../workflow/report/drift_curves.rst",
            category="Accuracy",
            subcategory="Ablation effects",
        ),
        png=report(
            "reports/figures/drift_curves.png",
            caption="../workflow/report/drift_curves.rst",
            category="Accuracy",
            subcategory="Ablation effects",
        ),
        pdf="reports/figures/drift_curves.pdf",
    log:
        "logs/reports/figures/drift_curves.log",
    benchmark:
        "benchmarks/reports/figures/drift_curves.tsv"
    conda:
        ENV
    threads: 1
    params:
        runs=DRIFT_RUNS,
        display=REPORT_VARIANTS,
        drift_points=config["evaluation"]["drift_points"],
    script:
        "../workflow/scripts/plot_drift_curves.py"


if DRIFT_RUNS:
    register_final(*rules.plot_drift_curves.output)
