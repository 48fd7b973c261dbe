# Rules of the 'models' stage (see docs/design.md): train every variant for every seed, predict
# the validation and test scans with a sliding window, score the test predictions, and collect
# the training statistics (parameters, samples/s, peak memory) for the report.
# A variant is a config entry (config/README.md, "variants"); its entry decides which upstream
# files its jobs need (flow for flow variants, embeddings + groups for the contrastive priors).
from ultrasodm.models.variants import training_entry, variant_inputs


rule train_model:
    input:
        unpack(
            lambda w: {
                **variant_inputs(config, w.variant, "train"),
                **variant_inputs(config, w.variant, "val"),
                "tracking": TRACKING_MARKER,
            }
        ),
    output:
        model="results/models/{variant}/seed{seed}/model.pt",
        stats="results/models/{variant}/seed{seed}/train_stats.json",
    log:
        "logs/models/{variant}/seed{seed}/model.log",
    benchmark:
        "benchmarks/models/{variant}/seed{seed}/train.tsv"
    conda:
        ENV
    threads: 1
    params:
        # what the result depends on, so that changing it (and only it) retrains
        training={k: v for k, v in config["training"].items() if k != "predict"},
        variant=lambda wildcards: training_entry(config, wildcards.variant),
        weighting=lambda wildcards: (
            config["uncertainty"]["weighting"]
            if training_entry(config, wildcards.variant).get("uncertainty_weighting")
            else None
        ),
        device=config["device"],
    script:
        "../workflow/scripts/train_model.py"


rule predict_scans:
    input:
        unpack(
            lambda w: {
                "model": f"results/models/{w.variant}/seed{w.seed}/model.pt",
                **variant_inputs(config, w.variant, w.split),
            }
        ),
    output:
        predictions="results/predictions/{variant}/seed{seed}/{split}.h5",
    log:
        "logs/predictions/{variant}/seed{seed}/{split}.log",
    benchmark:
        "benchmarks/predictions/{variant}/seed{seed}/{split}.tsv"
    conda:
        ENV
    threads: 1
    params:
        predict=config["training"]["predict"],
        window=config["training"]["predict"]["window"] or config["training"]["curriculum"]["end"],
        device=config["device"],
    script:
        "../workflow/scripts/predict_scans.py"


rule evaluate_predictions:
    input:
        predictions="results/predictions/{variant}/seed{seed}/{split}.h5",
        cache="results/cache/{split}.h5",
        tracking=TRACKING_MARKER,
    output:
        table="results/metrics/{variant}/seed{seed}/{split}_per_scan.csv",
        summary="results/metrics/{variant}/seed{seed}/{split}_summary.json",
    log:
        "logs/metrics/{variant}/seed{seed}/{split}.log",
    benchmark:
        "benchmarks/metrics/{variant}/seed{seed}/{split}.tsv"
    conda:
        ENV
    threads: 1
    params:
        evaluation=config["evaluation"],
    script:
        "../workflow/scripts/evaluate_predictions.py"


rule collect_train_stats:
    input:
        stats=expand("results/models/{variant}/seed{seed}/train_stats.json", variant=VARIANTS, seed=SEEDS),
        benchmarks=expand("benchmarks/models/{variant}/seed{seed}/train.tsv", variant=VARIANTS, seed=SEEDS),
    output:
        table="results/models/train_stats.csv",
    log:
        "logs/models/train_stats.log",
    benchmark:
        "benchmarks/models/train_stats.tsv"
    conda:
        ENV
    threads: 1
    script:
        "../workflow/scripts/collect_train_stats.py"


register_final(
    *expand(
        "results/metrics/{variant}/seed{seed}/test_{name}",
        variant=VARIANTS,
        seed=SEEDS,
        name=["per_scan.csv", "summary.json"],
    ),
    *expand("results/predictions/{variant}/seed{seed}/val.h5", variant=VARIANTS, seed=SEEDS),
    "results/models/train_stats.csv",
)
