# Rule of the 'summary' step (see docs/design.md): reports/summary.md, the run's results on one page,
# assembled from tables the run already wrote (ultrasodm.reporting.summary). Its header names the
# commit the run ran on (at plan time: a commit or a change of the working tree re-runs this rule
# alone) and the machine-speed reference of the same run.
#
# Its inputs are those of the candidate tables below that this workflow and config make (they are
# final outputs: registered with register_final by their own rule files), so a config without a
# HITL variant or without an ablation-effects table still gets its page.
# It reads the runtime table, so it is left out of collect_benchmarks' inputs (which are every
# other final output; rules/performance.smk), has no benchmark file, and runs last.
from ultrasodm.reporting.summary import SummaryPlan, source_commit

SUMMARY_OUTPUT = "reports/summary.md"
SUMMARY_TABLES = {
    "table2": "reports/tables/table2.md",
    "table1": "reports/tables/table1.md",
    "ablation": "reports/tables/ablation_summary.md",  # the steps' DE / GPE effects (the full table: ablation_effects.md)
    "targets": "reports/tables/uncertainty_targets.csv",
    "runtime": RUNTIME_OUTPUTS["md"],
    "machine_speed": MACHINE_SPEED,
}
BENCH.runtime_outputs.append(SUMMARY_OUTPUT)
SUMMARY = SummaryPlan(SUMMARY_TABLES, final_targets)


rule write_summary:
    input:
        unpack(SUMMARY.inputs),
    output:
        md=report(SUMMARY_OUTPUT, caption="../workflow/report/summary.rst", category="Summary"),
    log:
        "logs/reports/summary.log",
    conda:
        ENV
    threads: 1
    params:
        commit=source_commit(workflow.basedir),
    script:
        "../workflow/scripts/write_summary.py"


register_final(SUMMARY_OUTPUT)
