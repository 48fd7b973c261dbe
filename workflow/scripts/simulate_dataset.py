"""Rule simulate_dataset: write the built-in synthetic TUS-REC dataset into the data root."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.simulate import simulate_dataset

    # One subject per thread, each with single-threaded torch operations (see simulate_dataset).
    simulate_dataset(smk.output.root, smk.params.simulate, seed=smk.params.simulate["seed"], workers=smk.threads)
