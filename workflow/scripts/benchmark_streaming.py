"""Rule benchmark_streaming: per-frame streaming vs re-running the window, full model, K MC passes."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.bench.streaming import StreamingSettings, benchmark_streaming

    inp = smk.input
    split_files = {name: inp.get(name) for name in ("cache", "flow", "embedding", "group")}
    benchmark_streaming(
        inp.model,
        split_files,
        StreamingSettings.from_dict(smk.params.settings),
        json_path=smk.output.json,
        csv_path=smk.output.csv,
        png_path=smk.output.png,
        pdf_path=smk.output.pdf,
        thresholds_path=inp.get("thresholds"),
        encoder_path=inp.get("encoder"),
        threads=smk.threads,
    )
