# Rules of the 'simulate' stage (see docs/design.md): the built-in synthetic TUS-REC dataset
# (only when data.source is "synthetic"; real data are read from data.root as they are) and a
# figure of a few frames beside their 3-D trajectories, to judge that the data look like ultrasound.
from pathlib import Path as _Path

_DATA_NAME = _Path(DATA_ROOT).name


if config["data"]["source"] == "synthetic":

    rule simulate_dataset:
        output:
            root=directory(DATA_ROOT),
        log:
            f"logs/data/{_DATA_NAME}.log",
        benchmark:
            f"benchmarks/data/{_DATA_NAME}.tsv"
        conda:
            ENV
        threads: 2
        params:
            simulate=config["simulate"],
        script:
            "../workflow/scripts/simulate_dataset.py"


rule plot_data_overview:
    input:
        root=DATA_ROOT,
    output:
        png=report(
            "reports/figures/data_overview.png",
            caption="../workflow/report/data_overview.rst",
            category="Data",
        ),
        pdf="reports/figures/data_overview.pdf",
    log:
        "logs/reports/figures/data_overview.log",
    benchmark:
        "benchmarks/reports/figures/data_overview.tsv"
    conda:
        ENV
    threads: 1
    script:
        "../workflow/scripts/plot_data_overview.py"


register_final("reports/figures/data_overview.png", "reports/figures/data_overview.pdf")
