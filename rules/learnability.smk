# Rules of the 'learnability' stage (see docs/design.md): before any network is trained, can the
# poses be read from these frames at all? Label audit, ceilings through the project's metrics, a
# closed-form linear probe on flow and similarity features, the speckle decorrelation curve, and the
# pass criterion (probe FD <= 0.5 x no-motion FD on the val split, Par and Per separately).
# No network, ~10 s on one core. The logic is in ultrasodm.learnability.
# network_context: the flow variants' causal flow context (pairs), which the probe_network row is given too
LEARN = {
    **config["learnability"],
    "network_context": config["training"]["architecture"].get("flow_context", 0),
}
# the optional second split the ceilings are also reported on (for reading the networks' results)
LEARN_COMPARE = (
    {
        "compare_cache": f"results/cache/{LEARN['compare_split']}.h5",
        "compare_flow": f"results/flow/{LEARN['compare_split']}.h5",
    }
    if LEARN.get("compare_split")
    else {}
)


rule assess_learnability:
    input:
        **LEARN_COMPARE,
        fit_cache=f"results/cache/{LEARN['fit_split']}.h5",
        fit_flow=f"results/flow/{LEARN['fit_split']}.h5",
        eval_cache=f"results/cache/{LEARN['eval_split']}.h5",
        eval_flow=f"results/flow/{LEARN['eval_split']}.h5",
    output:
        csv=report(
            "reports/tables/learnability.csv",
            caption="../workflow/report/learnability_table.rst",
            category="Data",
            subcategory="Learnability",
            labels={"table": "learnability", "format": "CSV"},
        ),
        md=report(
            "reports/tables/learnability.md",
            caption="../workflow/report/learnability_table.rst",
            category="Data",
            subcategory="Learnability",
            labels={"table": "learnability", "format": "Markdown"},
        ),
        png=report(
            "reports/figures/learnability.png",
            caption="../workflow/report/learnability.rst",
            category="Data",
            subcategory="Learnability",
            labels={"figure": "learnability"},
        ),
    log:
        "logs/learnability/assess_learnability.log",
    benchmark:
        "benchmarks/learnability/assess_learnability.tsv"
    conda:
        ENV
    threads: 1
    params:
        learnability=LEARN,
    script:
        "../workflow/scripts/assess_learnability.py"


register_final(*rules.assess_learnability.output)
