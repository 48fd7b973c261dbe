"""Stage 0, shared by every stage: errors, small utilities (atomic writes, threads, JSON), the config
loader, the label geometry (6-DoF <-> matrices, chaining) and the MLflow side channel.
Imports nothing else of the project."""
