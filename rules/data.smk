# Rules of the 'data' stage (see docs/design.md): validate the dataset root, split its subjects
# into folds, and cache each split at model resolution with the labels precomputed.


rule validate_dataset:
    input:
        # the dataset root: written by simulate_dataset (data.source: synthetic) or real TUS-REC data
        root=DATA_INPUT,
    output:
        report="results/validation/report.json",
    log:
        "logs/validation/report.log",
    benchmark:
        "benchmarks/validation/report.tsv"
    conda:
        ENV
    threads: 1
    params:
        min_frames=config["data"]["min_frames"],
        skip_bad=config["data"]["skip_bad_scans"],
        rotation_tol=config["data"]["rotation_tol"],
    script:
        "../workflow/scripts/validate_dataset.py"


# The validation report as an input: local(), like DATA_INPUT, so that cross-validation's fold
# modules read this one report of the dataset instead of validating it again.
VALIDATION_REPORT = local("results/validation/report.json")

# split.test_subjects: held_out reads the simulator's held-out subjects from the dataset root
_HELD_OUT_ROOT = {"root": DATA_INPUT} if config["split"]["test_subjects"] == "held_out" else {}


rule split_subjects:
    input:
        **_HELD_OUT_ROOT,
        report=VALIDATION_REPORT,
    output:
        split="results/splits/split.json",
    log:
        "logs/splits/split.log",
    benchmark:
        "benchmarks/splits/split.tsv"
    conda:
        ENV
    threads: 1
    params:
        split=config["split"],
    script:
        "../workflow/scripts/split_subjects.py"


rule preprocess:
    input:
        report=VALIDATION_REPORT,
        split="results/splits/split.json",
    output:
        cache="results/cache/{split}.h5",
    log:
        "logs/cache/{split}.log",
    benchmark:
        "benchmarks/cache/{split}.tsv"
    conda:
        ENV
    threads: 1
    params:
        image_size=config["preprocess"]["image_size"],
        dataset=config["data"]["name"],
    script:
        "../workflow/scripts/preprocess.py"


register_final(
    "results/validation/report.json",
    "results/splits/split.json",
    *expand("results/cache/{split}.h5", split=SPLITS),
)
