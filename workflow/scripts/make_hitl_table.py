"""Rule make_hitl_table: AUROC, prompt accuracy and drift before / after reacquisition per variant;
then the uncertainty targets, met or missed and by how much."""

from ultrasodm.core.rulekit import rule_job, step

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.collect import run_paths
    from ultrasodm.reporting.jobs import make_hitl_table, uncertainty_targets_job

    inp, runs = smk.input, smk.params.runs
    synthetic = "prompts" in inp.keys()
    with step("make_hitl_table"):
        make_hitl_table(
            run_paths(inp.reports, runs),
            {fmt: path for fmt, path in smk.output.items() if fmt != "targets"},
            prompts=run_paths(inp.prompts, runs) if synthetic else None,
            reacquisition=run_paths(inp.reacquisition, runs) if "reacquisition" in inp.keys() else None,
            display=smk.params.display,
        )
    with step("uncertainty_targets"):
        uncertainty_targets_job(
            smk.params.targets,
            list(inp.estimators),
            list(inp.reports),
            list(inp.prompts) if synthetic else None,
            list(inp.reacquisition_tables) if "reacquisition_tables" in inp.keys() else None,
            smk.output.targets,
        )
