"""The paper's Human-in-the-Loop layer ("Human-in-the-Loop Clinical Integration").

Modules (pure logic over arrays and models; I/O only in ``jobs``, ``predict``, ``frames``):

- ``uncertainty``: K MC-dropout passes, the paper's mu_t and sigma_t^2 (``mc_dropout_samples``,
  ``predictive_moments``, ``mc_dropout_predict``);
- ``predict``: MC-dropout sliding-window prediction of whole scans (the inference module's window);
- ``calibration``: per-frame local error, tau1 / tau2 on validation, AUROC / Spearman / reliability;
- ``gate``: the three-level rule safe / caution / critical and the thresholds file;
- ``diagnostics``: causal image and optical-flow features of each frame;
- ``prompts``: the four operator prompts from level + diagnostics, accuracy against injected events;
- ``saliency``: integrated gradients through the Dual-Mamba encoder, the sigma^2 heatmap;
- ``stream``: the per-frame safety loop (frames in; pose, sigma^2, level, prompt out);
- ``reacquisition``: closed-loop re-rendering of critical frames on the synthetic data;
- ``weighting``: uncertainty-weighted training (loss weights from MC-dropout);
- ``frames``, ``figures``, ``jobs``, ``plan``: per-frame tables, figures, rule jobs, rule inputs.

Nothing is imported here, so that the rule files can import ``ultrasodm.hitl.plan`` without torch.
"""
