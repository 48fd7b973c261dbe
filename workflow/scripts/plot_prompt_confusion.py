"""Rule plot_prompt_confusion: confusion matrices over seeds and the prompt-accuracy table."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.prompt_jobs import plot_prompts_job

    inp, out = smk.input, smk.output
    plot_prompts_job(dict(enumerate(inp.confusions)), dict(enumerate(inp.summaries)), out.table, out.png, out.pdf)
