"""Stage 5, uncertainty of a trained pose network: K MC-dropout passes and the paper's mu_t /
sigma_t^2 (``mc_dropout``), the three-level gate (``gate``), calibration of tau1 / tau2 with
AUROC / Spearman / reliability (``calibration``), and uncertainty-weighted training (``weighting``).
Nothing is imported here, so that ``gate`` stays importable without torch."""
