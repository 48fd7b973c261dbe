# Opt-in: Table 1's comparison methods with three training seeds each, as the paper reports them
# (mean (SD) over 3 runs). The default run trains them once: they are rows of Table 1, not steps of
# the ablation, so their seeds buy no confidence interval, and the default run is past its 30-minute
# budget (README, Results). The Linear row has no network: one seed is its only result.
#
#   snakemake --cores 2 --configfile config/ablations/comparison_seeds.yaml
#
# Cost: 6 more trainings (CNN-OF, DC2-Net, UltrasOM; ~30-60 s each on the 2-core machine) and their
# evaluation.
variants:
  cnn_of:
    seeds: [0, 1, 2]
  dc2net:
    seeds: [0, 1, 2]
  ultrasom:
    seeds: [0, 1, 2]
