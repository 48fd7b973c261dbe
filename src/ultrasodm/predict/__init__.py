"""Stage 7, prediction of whole scans with a trained model: the sliding window chained into global
transforms (``window``), its MC-dropout version (``mc``) and the per-frame streaming predictor
(``streaming``)."""
