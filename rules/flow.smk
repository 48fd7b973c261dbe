# Rules of the 'flow' stage (see docs/design.md): dense optical flow between consecutive frames,
# precomputed once per split at the model resolution so that training never recomputes it.


rule precompute_flow:
    input:
        cache="results/cache/{split}.h5",
    output:
        flow="results/flow/{split}.h5",
        throughput="benchmarks/flow/{split}.json",
    log:
        "logs/flow/{split}.log",
    benchmark:
        "benchmarks/flow/{split}.tsv"
    conda:
        ENV
    threads: 1
    params:
        flow=config["flow"],
    script:
        "../workflow/scripts/precompute_flow.py"


register_final(*expand("results/flow/{split}.h5", split=SPLITS))
