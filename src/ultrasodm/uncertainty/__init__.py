"""Stage 5, uncertainty of a trained pose network: K MC-dropout passes and the paper's mu_t /
sigma_t^2 (``mc_dropout``), the three-level gate (``gate``), calibration of tau1 / tau2 with
AUROC / Spearman / reliability (``calibration``), uncertainty-weighted training (``weighting``), the
estimators compared (``estimators``) and the acquisition-failure estimator: the causal frame
diagnostics (``diagnostics``) and the classifier on them (``acquisition``). The last two live here,
below the HITL layer, so that the apply stage can gate with the acquisition estimator too.
Nothing is imported here, so that ``gate`` stays importable without torch."""
