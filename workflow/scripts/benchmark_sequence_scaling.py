"""Rule benchmark_sequence_scaling: Mamba vs transformer time and peak memory for L = 64 ... 4096."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.bench.scaling import ScalingSettings, benchmark_sequence_scaling

    settings = ScalingSettings.from_dict(smk.params.settings)
    benchmark_sequence_scaling(
        settings,
        json_path=smk.output.json,
        csv_path=smk.output.csv,
        png_path=smk.output.png,
        pdf_path=smk.output.pdf,
        threads=smk.threads,
    )
