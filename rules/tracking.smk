# Rules of the 'tracking' stage (see docs/design.md): MLflow as a side channel.
# init_tracking creates the SQLite schema and the experiment once, before any run (several
# processes creating a new SQLite store at once crash inside MLflow's migration; it holds a lock
# on the store while it does, since cross-validation's fold modules each run their own). Tracked rules
# take its small marker as input (TRACKING_MARKER, rules/common.smk) -- never the database --
# wrapped in ancient() so that re-creating the store (or deleting results/mlflow/) does not make
# every trained model out of date.


rule init_tracking:
    output:
        marker=TRACKING_MARKER_PATH,
    log:
        "logs/mlflow/initialised.log",
    benchmark:
        "benchmarks/mlflow/initialised.tsv"
    conda:
        ENV
    threads: 1
    params:
        tracking=config["tracking"],
    script:
        "../workflow/scripts/init_tracking.py"
