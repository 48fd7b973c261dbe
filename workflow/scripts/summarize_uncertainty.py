"""Rule summarize_uncertainty: calibration table over variants and seeds, estimator table, reliability figure, risk-coverage figure."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.uncertainty_jobs import summarize_uncertainty_job

    reports = {str(i): p for i, p in enumerate(smk.input.reports)}
    summarize_uncertainty_job(
        reports,
        smk.output.table,
        smk.output.png,
        smk.output.pdf,
        estimators=list(smk.input.estimators),
        costs=list(smk.input.costs),
        estimators_out=smk.output.estimators,
        risk_outs=(smk.output.risk_png, smk.output.risk_pdf),
    )
