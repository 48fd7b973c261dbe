"""Learnability stage: label audit, ceilings, a closed-form linear probe and the speckle
decorrelation curve, before any network is trained (``stage.run_learnability``; rule
``learnability`` in rules/learnability.smk). Imports only core, data, simulate, priors, models
and metrics (import-linter layers contract in pyproject.toml)."""
