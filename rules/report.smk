# Rules of the 'report' stage (see docs/design.md): the paper's tables (Table 1, Table 2, TUS-REC,
# human in the loop) and figures (trajectories, ablation, training curves, safety loop), every one
# wrapped in report() so that `snakemake --report reports/report.html` shows it with its caption.
# The logic is in ultrasodm.reporting; the scripts only pass paths.
from ultrasodm.core.errors import ConfigError
from ultrasodm.models.variants import variant_display
from ultrasodm.training.plan import predict_window

REPORT_CFG = config["report"]
# label, role and colour of every variant (its config entry), in row order
REPORT_VARIANTS = variant_display(config)
# (variant, seed) of every run (a variant's own seeds or the top-level ones), in the order of the
# per-run inputs below.
REPORT_RUNS = [[v, s] for v, s in RUNS]

_REPORT_TRAJ = REPORT_CFG["trajectory"]
TRAJECTORY_VARIANTS = [v for v in _REPORT_TRAJ["variants"] if v in VARIANTS]
TRAJECTORY_SEED = str(_REPORT_TRAJ["seed"]) if _REPORT_TRAJ["seed"] is not None else (SEEDS[0] if SEEDS else None)
if TRAJECTORY_SEED is not None and TRAJECTORY_SEED not in SEEDS:
    raise ConfigError(f"report.trajectory.seed: {TRAJECTORY_SEED} is not one of seeds {SEEDS}")


# One report entry per table format, under <category> / <table>: the HTML version shows in the
# report, the CSV, Markdown and LaTeX versions download from the same place.
REPORT_TABLE_FORMATS = {"html": "HTML", "csv": "CSV", "md": "Markdown", "tex": "LaTeX"}
REPORT_METRIC_TABLES = {"table1": "Table 1", "table2": "Table 2", "tusrec": "TUS-REC"}
REPORT_METRIC_TABLE_OUTPUTS = {
    f"{name}_{fmt}": report(
        f"reports/tables/{name}.{fmt}",
        caption=f"../workflow/report/table_{name}.rst",
        category="Accuracy",
        subcategory=label,
        labels={"table": label, "format": fmt_name},
    )
    for name, label in REPORT_METRIC_TABLES.items()
    for fmt, fmt_name in REPORT_TABLE_FORMATS.items()
}


rule make_tables:
    input:
        per_scan=[f"results/metrics/{v}/seed{s}/test_per_scan.csv" for v, s in RUNS],
    output:
        **REPORT_METRIC_TABLE_OUTPUTS,
    log:
        "logs/reports/tables/metric_tables.log",
    benchmark:
        "benchmarks/reports/tables/metric_tables.tsv"
    conda:
        ENV
    threads: 1
    params:
        runs=REPORT_RUNS,
        display=REPORT_VARIANTS,
    script:
        "../workflow/scripts/make_tables.py"


rule plot_ablation:
    input:
        per_scan=[f"results/metrics/{v}/seed{s}/test_per_scan.csv" for v, s in RUNS],
    output:
        png=report(
            "reports/figures/ablation.png",
            caption="../workflow/report/ablation.rst",
            category="Accuracy",
            subcategory="Ablation",
        ),
        pdf="reports/figures/ablation.pdf",
    log:
        "logs/reports/figures/ablation.log",
    benchmark:
        "benchmarks/reports/figures/ablation.tsv"
    conda:
        ENV
    threads: 1
    params:
        runs=REPORT_RUNS,
        metrics=REPORT_CFG["ablation_metrics"],
        display=REPORT_VARIANTS,
    script:
        "../workflow/scripts/plot_ablation.py"


rule plot_training_curves:
    input:
        stats=[f"results/models/{v}/seed{s}/train_stats.json" for v, s in RUNS],
    output:
        png=report(
            "reports/figures/training_curves.png",
            caption="../workflow/report/training_curves.rst",
            category="Training",
        ),
        pdf="reports/figures/training_curves.pdf",
    log:
        "logs/reports/figures/training_curves.log",
    benchmark:
        "benchmarks/reports/figures/training_curves.tsv"
    conda:
        ENV
    threads: 1
    params:
        runs=REPORT_RUNS,
        display=REPORT_VARIANTS,
    script:
        "../workflow/scripts/plot_training_curves.py"


rule plot_trajectories:
    input:
        cache="results/cache/test.h5",
        predictions=expand(
            "results/predictions/{variant}/seed{seed}/test.h5", variant=TRAJECTORY_VARIANTS, seed=TRAJECTORY_SEED
        ),
    output:
        png=report(
            "reports/figures/trajectories.png",
            caption="../workflow/report/trajectories.rst",
            category="Accuracy",
            subcategory="Trajectories",
        ),
        pdf="reports/figures/trajectories.pdf",
    log:
        "logs/reports/figures/trajectories.log",
    benchmark:
        "benchmarks/reports/figures/trajectories.tsv"
    conda:
        ENV
    threads: 1
    params:
        variants=TRAJECTORY_VARIANTS,
        seed=TRAJECTORY_SEED,
        n_scans=_REPORT_TRAJ["n_scans"],
        scans=_REPORT_TRAJ["scans"],
        equal_axes=_REPORT_TRAJ["equal_axes"],
        display=REPORT_VARIANTS,
    script:
        "../workflow/scripts/plot_trajectories.py"


if VARIANTS and SEEDS:
    register_final(
        *rules.make_tables.output,
        *rules.plot_ablation.output,
        *rules.plot_training_curves.output,
    )
if TRAJECTORY_VARIANTS and TRAJECTORY_SEED is not None:
    register_final(*rules.plot_trajectories.output)


# --------------------------------------------------------------------------- human in the loop
# HITL (ultrasodm.hitl.plan.HitlPlan) comes from rules/hitl.smk (included before).
# Prompts and reacquisition need the simulator's events and phantoms: synthetic data only.
# make_hitl_table also writes the uncertainty targets table (met / missed, by how much): it reads
# the same runs, plus each variant's estimator comparison and the per-scan reacquisition tables.
HITL_TABLE_INPUTS = {
    "reports": HITL.runs("results/uncertainty/{variant}/seed{seed}/test_report.json"),
    "estimators": HITL.per_variant("results/uncertainty/{variant}/estimators.json"),
}
if HITL.synthetic:
    HITL_TABLE_INPUTS["prompts"] = HITL.runs("results/hitl/prompts/{variant}/seed{seed}/summary.json")
    HITL_TABLE_INPUTS["reacquisition"] = HITL.runs("results/hitl/reacquisition/{variant}/seed{seed}/summary.json")
    HITL_TABLE_INPUTS["reacquisition_tables"] = HITL.runs(
        "results/hitl/reacquisition/{variant}/seed{seed}/per_scan.csv"
    )
HITL_TABLE_OUTPUTS = {
    fmt: report(
        f"reports/tables/hitl.{fmt}",
        caption="../workflow/report/table_hitl.rst",
        category="Uncertainty",
        subcategory="HITL table",
        labels={"table": "HITL", "format": fmt_name},
    )
    for fmt, fmt_name in REPORT_TABLE_FORMATS.items()
}
HITL_TABLE_OUTPUTS["targets"] = report(
    "reports/tables/uncertainty_targets.csv",
    caption="../workflow/report/uncertainty_targets.rst",
    category="Uncertainty",
)


rule make_hitl_table:
    input:
        **HITL_TABLE_INPUTS,
    output:
        **HITL_TABLE_OUTPUTS,
    log:
        "logs/reports/tables/hitl.log",
    benchmark:
        "benchmarks/reports/tables/hitl.tsv"
    conda:
        ENV
    threads: 1
    params:
        runs=[[v, s] for v in HITL.variants for s in HITL_SEEDS],
        display=REPORT_VARIANTS,
        targets=config["uncertainty"]["targets"],
    script:
        "../workflow/scripts/make_hitl_table.py"


# The safety loop is drawn for the first HITL variant's first seed (one figure, not one per run).


rule plot_safety_loop:
    input:
        unpack(HITL.safety_loop_inputs),
    output:
        png=report(
            "reports/figures/safety_loop.png",
            caption="../workflow/report/safety_loop.rst",
            category="Uncertainty",
        ),
        pdf="reports/figures/safety_loop.pdf",
    log:
        "logs/reports/figures/safety_loop.log",
    benchmark:
        "benchmarks/reports/figures/safety_loop.tsv"
    conda:
        ENV
    threads: 1
    params:
        run=HITL.example_run,
        window=predict_window(config),
        ig_steps=config["hitl"]["saliency"]["ig_steps"],
        k=config["uncertainty"]["k"],
        mc_seed=config["uncertainty"]["seed"],
        scan=REPORT_CFG["safety_loop"]["scan"],
        n_examples=REPORT_CFG["safety_loop"]["n_examples"],
    script:
        "../workflow/scripts/plot_safety_loop.py"


if HITL.example_run:
    register_final(*rules.make_hitl_table.output, *rules.plot_safety_loop.output)
