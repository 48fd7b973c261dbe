# Rules of the 'models' stage (see docs/design.md): train every variant for every seed, predict
# and score its validation and test scans, and collect the training statistics (parameters,
# samples/s, peak memory) for the report.
# A variant is a config entry (config/README.md, "variants"); its entry decides which upstream
# files its jobs need (flow for flow variants, embeddings + groups for the contrastive priors).
# Input functions and params: ultrasodm.training.plan (tested there).
from ultrasodm.training.plan import ModelsPlan

MODELS = ModelsPlan(config, TRACKING_MARKER)


rule train_model:
    input:
        unpack(MODELS.train_inputs),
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
        config=MODELS.train_config,
    script:
        "../workflow/scripts/train_model.py"


# One job per variant predicts the validation and test scans of every seed's model with a sliding
# window and scores each (steps predict_scans and evaluate_predictions per seed and split, named
# in its log): one start-up of Python, torch, MLflow and matplotlib instead of one per seed. Its
# outputs are the per-(variant, seed) files of docs/design.md.
for _name, _seeds, _variants in MODELS.seed_groups():

    rule:
        name:
            _name
        input:
            unpack(MODELS.evaluate_inputs),
        output:
            **MODELS.evaluate_outputs(_seeds),
        # named after the rule: the runtime table tells the rules' jobs apart by their benchmark pattern
        log:
            f"logs/metrics/{{variant}}/{_name}.log",
        benchmark:
            f"benchmarks/metrics/{{variant}}/{_name}.tsv"
        wildcard_constraints:
            variant=_alternatives(_variants),
        conda:
            ENV
        threads: 1
        params:
            seeds=_seeds,
            splits=list(MODELS.splits),
            window=MODELS.window,
            # the display keys: this job tags the model run with them (label, role)
            config=declare(
                *TRACKED,
                "device",
                "evaluation",
                "training.predict.stride",
                "training.predict.batch_size",
                "variants.{variant}.label",
                "variants.{variant}.role",
            ),
        script:
            "../workflow/scripts/evaluate_model.py"


rule collect_train_stats:
    input:
        stats=[f"results/models/{v}/seed{s}/train_stats.json" for v, s in RUNS],
        benchmarks=[f"benchmarks/models/{v}/seed{s}/train.tsv" for v, s in RUNS],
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
    *[f"results/metrics/{v}/seed{s}/test_{name}" for v, s in RUNS for name in ("per_scan.csv", "summary.json")],
    *[f"results/predictions/{v}/seed{s}/val.h5" for v, s in RUNS],
    "results/models/train_stats.csv",
)
