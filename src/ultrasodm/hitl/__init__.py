"""Stage 11, the paper's Human-in-the-Loop layer ("Human-in-the-Loop Clinical Integration"), built on
the uncertainty stage (``ultrasodm.uncertainty``: MC-dropout, gate, calibration, the frame
diagnostics and the acquisition classifier) and the predictors
(``ultrasodm.predict``).

Modules (pure logic over arrays and models; I/O only in ``jobs`` and ``frames``):

- ``prompts``: the four operator prompts from level + diagnostics, accuracy against injected events;
- ``saliency``: integrated gradients through the Dual-Mamba encoder, the sigma^2 heatmap;
- ``stream``: the per-frame safety loop (frames in; pose, sigma^2, level, prompt out);
- ``reacquisition``: closed-loop re-rendering of critical frames on the synthetic data;
- ``frames``, ``figures``, ``jobs``, ``plan``: per-frame tables, figures, rule jobs, rule inputs.

Nothing is imported here, so that the rule files can import ``ultrasodm.hitl.plan`` without torch.
"""
