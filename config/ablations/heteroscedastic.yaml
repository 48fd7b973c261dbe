# Opt-in ablation: a heteroscedastic head beside the paper's MC dropout (issue 17). `ultrasodm_het`
# is UltrasODM whose regressor also predicts a variance per DoF, trained by a Gaussian negative
# log-likelihood with the mean detached (the mean learns from the paper's loss alone;
# uncertainty.heteroscedastic.nll_weight). Its stages name uncertainty, so it gets the whole HITL
# layer, and its estimator comparison has all four estimators: MC dropout (the paper), the seed
# ensemble, the head's predicted variance and their sum (aleatoric + ensemble variance); the default
# run compares MC dropout and the seed ensemble only (no variant there has a head).
#
#   snakemake --cores 2 --configfile config/ablations/heteroscedastic.yaml
#
# Cost on the default synthetic data: +3 trainings (seeds 0-2) and the HITL jobs of one more variant
# (predict_uncertainty x 3, calibrate_uncertainty, prompts and reacquisition x 3, the estimator
# benchmark), which is why it is not in the default run.
variants:
  ultrasodm_het:
    description: "UltrasODM with a heteroscedastic head: also predicts a variance per DoF (Gaussian NLL, mean detached; pair: ultrasodm)"
    label: UltrasODM + heteroscedastic head
    role: extra
    stages: [uncertainty]
    components: {encoder: efficientnet, flow: blend, tokens: patch, priors: true, temporal: inner_mamba, streams: [fps, nps]}
    heteroscedastic: true
    parent: ultrasodm              # one factor: the variance head and its loss term
    changes: [heteroscedastic, loss.nll]
    seeds: [0, 1, 2]               # the HITL layer's seeds
