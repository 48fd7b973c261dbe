# Five-fold cross-validation of the TUS-REC2024 run, as the challenge's baselines evaluate: every
# fold of config/tusrec2024.yaml takes the test role in turn (rules/crossval.smk), and
# reports/tables/crossval_* give mean (SD) over folds and seeds. Read it after tusrec2024.yaml:
#
#   snakemake --cores 8 --configfile config/tusrec2024.yaml config/tusrec2024_crossval.yaml
#
# Each fold's run caches its own splits and computes their flow again, so the data and models
# stages cost five times the single-split run's (docs/cluster.md); the configured test fold's run
# is the workflow's own. Set cross_validate_folds to a list to run fewer folds.
split:
  cross_validate: true
  cross_validate_folds: null
