# Opt-in ablation: where MC-dropout samples. `ultrasodm` keeps all its dropout in the regressor, so
# its K passes differ only there; `ultrasodm_td` also drops out the tokens entering the Inner / Dual
# Mamba (architecture.token_dropout), so sigma^2 reflects the temporal model too. It gets the whole
# uncertainty layer and a streaming benchmark (its stages), and comes after the default rows.
#
#   snakemake --cores 2 --configfile config/ablations/token_dropout.yaml
#
# Measured on the default synthetic data (2-core machine, 3 seeds, test split, run of 2026-12-14):
# AUROC of sigma^2 for unacceptable frames 0.521 (SD 0.022) against 0.509 (0.006) for `ultrasodm`,
# Spearman 0.039 (0.038) against -0.006 (0.012): within the seed spread, so not worth its cost by
# default (+3 trainings and the HITL jobs: 22.7 instead of ~18 min; streaming 52 instead of 123 fps).
variants:
  ultrasodm_td:
    description: "UltrasODM with MC-dropout on the temporal tokens too (pair: ultrasodm, whose dropout is in the regressor only)"
    label: UltrasODM + token dropout
    role: extra
    stages: [uncertainty, streaming]
    components: {encoder: efficientnet, flow: blend, tokens: patch, priors: true, temporal: inner_mamba, streams: [fps, nps]}
    architecture: {token_dropout: 0.3}
    parent: ultrasodm              # one factor: where the dropout samples
    changes: [architecture.token_dropout]
    seeds: [0, 1, 2]               # the HITL layer's seeds
