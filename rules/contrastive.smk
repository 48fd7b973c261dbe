# Rules of the 'contrastive' stage (see docs/design.md): the frame encoder f_phi trained with the
# paper's triplet loss, per-frame embeddings, DBSCAN motion groups (soft priors for the models,
# never a cut of the sequence), and the check of the paper's claim that the groups are the
# forward / backward / transition motion phases.
# Only the config keys a rule's job reads are its params (declare, rules/common.smk), so that e.g.
# a new variant does not retrain the encoder; MLflow logs those keys as the run's params.


rule pretrain_contrastive:
    input:
        train="results/cache/train.h5",
        val="results/cache/val.h5",
        tracking=TRACKING_MARKER,
    output:
        encoder="results/contrastive/encoder.pt",
        curve="results/contrastive/loss.csv",
    log:
        "logs/contrastive/encoder.log",
    benchmark:
        "benchmarks/contrastive/encoder.tsv"
    conda:
        ENV
    threads: 1
    params:
        config=declare(*TRACKED, "device", "contrastive"),
    script:
        "../workflow/scripts/pretrain_contrastive.py"


rule embed_frames:
    input:
        encoder="results/contrastive/encoder.pt",
        cache="results/cache/{split}.h5",
    output:
        embeddings="results/embeddings/{split}.h5",
    log:
        "logs/embeddings/{split}.log",
    benchmark:
        "benchmarks/embeddings/{split}.tsv"
    conda:
        ENV
    threads: 1
    params:
        device=config["device"],
    script:
        "../workflow/scripts/embed_frames.py"


rule group_frames:
    input:
        embeddings="results/embeddings/{split}.h5",
    output:
        groups="results/groups/{split}.h5",
    log:
        "logs/groups/{split}.log",
    benchmark:
        "benchmarks/groups/{split}.tsv"
    conda:
        ENV
    threads: 1
    params:
        eps=config["grouping"]["eps"],
        min_samples=config["grouping"]["min_samples"],
    script:
        "../workflow/scripts/group_frames.py"


rule score_motion_phases:
    input:
        caches=expand("results/cache/{split}.h5", split=SPLITS),
        groups=expand("results/groups/{split}.h5", split=SPLITS),
        embeddings=expand("results/embeddings/{split}.h5", split=SPLITS),
        tracking=TRACKING_MARKER,
    output:
        table=report(
            "results/groups/phase_agreement.csv",
            caption="../workflow/report/phase_agreement.rst",
            category="Contrastive embedding",
        ),
        summary="results/groups/phase_agreement.json",
    log:
        "logs/groups/phase_agreement.log",
    benchmark:
        "benchmarks/groups/phase_agreement.tsv"
    conda:
        ENV
    threads: 1
    params:
        splits=SPLITS,
        config=declare(*TRACKED, "grouping", "-grouping.figure_scan"),
    script:
        "../workflow/scripts/score_motion_phases.py"


rule plot_embeddings:
    input:
        cache="results/cache/test.h5",
        embeddings="results/embeddings/test.h5",
        groups="results/groups/test.h5",
    output:
        png=report(
            "reports/figures/embeddings.png",
            caption="../workflow/report/embeddings.rst",
            category="Contrastive embedding",
        ),
        pdf="reports/figures/embeddings.pdf",
    log:
        "logs/figures/embeddings.log",
    benchmark:
        "benchmarks/figures/embeddings.tsv"
    conda:
        ENV
    threads: 1
    params:
        grouping=config["grouping"],
    script:
        "../workflow/scripts/plot_embeddings.py"


register_final(
    "results/contrastive/encoder.pt",
    *expand("results/embeddings/{split}.h5", split=SPLITS),
    *expand("results/groups/{split}.h5", split=SPLITS),
    "results/groups/phase_agreement.csv",
    "results/groups/phase_agreement.json",
    "reports/figures/embeddings.png",
    "reports/figures/embeddings.pdf",
)
