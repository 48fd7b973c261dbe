"""Stage 1, data: TUS-REC files (``io``), dataset validation (``validate``), the subject-level split
(``split``) and the per-split cache at model resolution (``preprocess``)."""
