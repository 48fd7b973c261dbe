"""Stage 3, priors computed before any pose network: optical flow (``flow``), the triplet-loss frame
encoder (``contrastive``) and DBSCAN motion groups (``grouping``)."""
