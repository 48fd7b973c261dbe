"""Rule benchmark_machine_speed: fixed single-thread workloads timed in this run (the runtime
table's machine-speed reference)."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.bench.machine import measure_machine_speed, speed_line

    print(speed_line(measure_machine_speed(smk.output.json, seed=smk.params.seed)))
