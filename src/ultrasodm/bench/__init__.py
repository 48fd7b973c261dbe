"""Performance measurements: sequence scaling of the temporal module, streaming inference speed,
and the wall time of the workflow's own rules. Every benchmark writes numbers to files (JSON/CSV
under ``benchmarks/``, figures under ``reports/figures/``); none of them is a timed unit test."""
