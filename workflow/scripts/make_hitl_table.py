"""Rule make_hitl_table: AUROC, prompt accuracy and drift before / after reacquisition per variant."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.collect import run_paths
    from ultrasodm.reporting.jobs import make_hitl_table

    inp, runs = smk.input, smk.params.runs
    make_hitl_table(
        run_paths(inp.reports, runs),
        dict(smk.output.items()),
        prompts=run_paths(inp.prompts, runs) if "prompts" in inp.keys() else None,
        reacquisition=run_paths(inp.reacquisition, runs) if "reacquisition" in inp.keys() else None,
        display=smk.params.display,
    )
