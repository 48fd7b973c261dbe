"""File names inside an apply output folder (``results/apply/{variant}/{split}/``), shared by
``apply`` (which writes them) and ``export`` (which reads the predictions)."""

PREDICTIONS_FILE = "predictions.h5"
SUMMARY_FILE = "summary.csv"
EXPORT_DIR = "export"  # TUS-REC arrays of every scan, <key>.h5 (kept with apply.keep_exports)
