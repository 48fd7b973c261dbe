"""File names inside an apply output folder (``results/apply/{variant}/{split}/``), shared by
``apply`` (which writes them) and ``export`` (which reads the predictions)."""

PREDICTIONS_FILE = "predictions.h5"
SUMMARY_FILE = "summary.csv"
