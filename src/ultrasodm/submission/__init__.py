"""Stage 10, the submission path on raw held-out scans: ``apply`` (``ultrasodm predict``), ``export``
(TUS-REC GP / GL / LP / LL arrays) and ``score`` (``ultrasodm score``)."""
